"""Rebuild BENCHMARKS.md from the latest result files in benchmarks/results/.

Each benchmark command writes its own ``benchmarks/results/<name>.md`` (figures, the command that
produced them and the machine); this script puts them together in a fixed order:

    .venv/bin/python benchmarks/collect.py
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parent
ORDER = ["expert", "env", "physics_timestep", "physics_sleep", "feasibility", "feasibility_identity", "agreement",
         "reference", "plan_safety", "mutation", "mutation_generated", "scorer", "scorer_fast",
         "scorer_fast_new_model", "flops_scorer", "grounding", "grounding_diagnosis", "grounding_options",
         "scorer_diagnosis", "intent_diagnosis",
         "scorer_options", "workspace_long", "dataset_default", "dataset_repro", "dataset_repro_mujoco410", "dataset",
         "decision", "ranked_check", "decision_new_model", "robustness", "ablation_strategy", "ablation_n_candidates",
         "model_ablations", "lerobot", "lerobot_consensus", "lerobot_retreat", "lerobot_steps", "lerobot_same_command",
         "lerobot_train_seeds"]
HEADER = """# Benchmarks

Latest figures of every benchmark, each with the command that produced it and the machine.
Regenerate this file with `.venv/bin/python benchmarks/collect.py` after running the commands.
All runs are on the project's 2-core CPU machines unless stated otherwise; other jobs sharing the
machine inflate absolute times, which each section notes where it applied.
"""


def main() -> None:
    files = {p.stem: p for p in (ROOT / "results").glob("*.md")}
    names = [n for n in ORDER if n in files] + sorted(set(files) - set(ORDER))
    parts = [HEADER] + ["\n" + files[n].read_text().replace("\n# ", "\n## ", 1).lstrip().replace("# ", "## ", 1)
                        for n in names]
    (ROOT.parent / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"BENCHMARKS.md: {', '.join(names)}")


if __name__ == "__main__":
    main()
