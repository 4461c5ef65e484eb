"""The full fuzzing and fault-injection run: tried / typed error / crash / silent / hang per class.

    .venv/bin/python benchmarks/bench_robustness.py --report benchmarks/results/robustness.md  # the full run, ~7 min
    .venv/bin/python benchmarks/bench_robustness.py --scale 0.1     # a quick one (outputs/benchmarks/robustness.md)

Classes and cases: ``reranker.robustness`` (``cases``: inputs of ``select``, the checker, valid decisions,
``SelectConfig``, the env; ``faults``: checkpoints and calibration files, encoder folders, the scorer
worker, dataset resume) plus the peak memory of a decision at the corners of the supported range. Writes
``--report`` (default ``outputs/benchmarks/robustness.md``; ``benchmarks/results/robustness.md`` updates the
tracked figures); exits 1 unless there are 0 crashes, 0 silent
acceptances, 0 hangs and 0 refused valid inputs. Every case is drawn from ``--seed``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    import numpy as np

    from reranker.decision import DEFAULT_CHECKPOINT, Reranker, SelectConfig
    from reranker.feasibility import FeasibilityChecker
    from reranker.reports import default_report, write_report
    from reranker.robustness import cases as C
    from reranker.robustness import faults as F
    from reranker.robustness.harness import Tally
    from reranker.robustness.memory import MEMORY_BOUND_MIB

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--seed", type=int, default=0, help="seed of every generator the cases draw from")
    ap.add_argument("--scale", type=float, default=1.0, help="multiply every class's case count")
    ap.add_argument("--report", type=Path, default=default_report("robustness"),
                    help="Markdown report file (benchmarks/results/robustness.md updates the tracked figures)")
    ap.add_argument("--scorer", type=Path, default=DEFAULT_CHECKPOINT, help="scorer checkpoint to load and corrupt")
    ap.add_argument("--skip", nargs="*", default=[], help="classes to leave out: select checker decisions "
                    "config env checkpoints encoders worker resume memory")
    args = ap.parse_args()

    def n(k: int) -> int:
        return max(1, int(round(k * args.scale)))

    from reranker.robots import Robot

    # q_start outside the joint limits is refused by Robot.validate_q_start;
    # in a tree without it those cases would run the checker from 1e4 rad for minutes each
    limits = hasattr(Robot, "validate_q_start")
    rng = np.random.default_rng(args.seed)
    t_start = time.perf_counter()
    tally = Tally()
    scenes = [C.make_scene(args.seed + k, n=8) for k in range(4)]
    rr = Reranker.from_pretrained(args.scorer, config=SelectConfig(threshold=0.0))
    with tempfile.TemporaryDirectory(prefix="rr_fuzz_") as tmp:
        tmp = Path(tmp)
        steps = [
            ("select", lambda: C.select_cases(rr, scenes[0], rng, n(2000), limits=limits)),
            ("checker", lambda: C.checker_cases(FeasibilityChecker("panda"), scenes[1], rng, n(500))),
            ("decisions", lambda: C.decision_cases(rr, scenes, rng, n(300))),
            ("config", C.config_cases),
            ("env", lambda: C.env_cases(rng, n(300))),
            ("checkpoints", lambda: F.checkpoint_cases(args.scorer, tmp / "ckpt", rng, n(500))),
            ("encoders", lambda: F.encoder_cases(args.scorer, tmp / "enc")),
            ("worker", lambda: F.worker_cases(args.scorer, scenes[0], tmp / "worker", timed_close=True)),
            ("resume", lambda: F.resume_cases(tmp / "resume")),
        ]
        for name, build in steps:
            if name in args.skip:
                continue
            t = time.perf_counter()
            tally.run(build())
            print(f"{name}: {time.perf_counter() - t:.1f} s", flush=True)
    rr.close()
    memory = []
    if "memory" not in args.skip:
        for N, T in ((256, 256), (16, 4096), (64, 64)):
            out = subprocess.run([sys.executable, "-m", "reranker.robustness.memory", str(N), str(T), str(args.scorer)],
                                 capture_output=True, text=True, cwd=ROOT, check=True)
            m = json.loads(out.stdout.strip().splitlines()[-1])
            memory.append({**m, "N": N, "T": T, "seconds": m["decisions"][0]["seconds"]})
    elapsed = time.perf_counter() - t_start
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    lines = ["# Robustness: fuzzing and fault injection", "",
             f"`.venv/bin/python benchmarks/bench_robustness.py --seed {args.seed} --scale {args.scale:g} "
             f"--report {args.report}`: "
             f"{elapsed / 60:.1f} min on {cpu} ({len(__import__('os').sched_getaffinity(0))} cores), scorer "
             f"`{args.scorer.relative_to(ROOT) if args.scorer.is_relative_to(ROOT) else args.scorer}`.",
             "", "Outcomes (`reranker/robustness/harness.py`): *ok* a valid input returned a sane result, *typed* an "
             "invalid one got a project error with a message (required), *refused* a valid one got an error, *crash* "
             "any other exception or a wrong result, *silent* an invalid input was accepted, *hang* a call ran past "
             "its timeout. The scorer-worker cases also require every replaced worker's pid to be gone and "
             "`close()` to return within 1.5 s (1 s by construction, `CLOSE_TIMEOUT_S`, + 0.5 s of scheduling).", "",
             tally.markdown(), "",
             "q_start outside the joint limits (1e4 rad, degrees, 0.2 rad past a limit): "
             + ("included." if limits else "not included (no Robot.validate_q_start in this tree)."), ""]
    if memory:
        lines += [f"Peak memory of one decision (`python -m reranker.robustness.memory N T`, each in a fresh process; "
                  f"bound {MEMORY_BOUND_MIB} MiB above the loaded reranker):", "",
                  "| N x T | peak RSS before [MiB] | after [MiB] | increase [MiB] | decision [s] |",
                  "|---|---|---|---|---|"]
        lines += [f"| {m['N']} x {m['T']} | {m['peak_rss_before_mib']:.0f} | {m['peak_rss_after_mib']:.0f} | "
                  f"{m['increase_mib']:.0f} | {m['seconds']:.2f} |" for m in memory]
        lines.append("")
    lines += ["Failures:" if tally.failures else "Failures: none.", *tally.failure_lines(), "",
              "Cases tried, per class (each drawn repeatedly with its own generator where it has random parts):", ""]
    lines += [f"- **{cls}** ({len(names)}): " + "; ".join(names) for cls, names in tally.names.items()]
    write_report(args.report, "\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.report}")
    bad_memory = any(m["increase_mib"] > MEMORY_BOUND_MIB for m in memory)
    return 0 if tally.clean and not bad_memory else 1


if __name__ == "__main__":
    sys.exit(main())
