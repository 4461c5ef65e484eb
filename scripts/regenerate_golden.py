"""Regenerate the shipped model's golden decision: ``tests/golden/shipped_decision.{npz,json}``.

    .venv/bin/python scripts/regenerate_golden.py [--checkpoint reranker/checkpoints/default]

Run it after replacing the shipped checkpoint (or after a deliberate change of the decision), then commit
both files; ``tests/test_shipped_model.py`` checks them.

The scene: ``TabletopPanda-v0`` reset with ``GOLDEN_SEED``, ``N_CANDIDATES`` VLA-like sampler candidates drawn
with ``default_rng([0, GOLDEN_SEED])``, the egocentric image, the instruction and the start configuration. They
are stored in the ``.npz``, so the test needs neither the env nor the sampler (a change there does not move
the golden decision). The decision: ``Reranker.from_pretrained(checkpoint)``, the default ``SelectConfig`` with
the checkpoint's ``calibration.json``. Stored in the ``.json``: the checkpoint's tensor digest, the temperature,
the winner, the abstention, every candidate's p(aligned) before and after calibration, feasibility, reasons and
score terms, and the plan's duration and a few of its samples.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "shipped_decision"
GOLDEN_SEED = 3
N_CANDIDATES = 16
PLAN_SAMPLES = (0, 10, 50, 100, -1)  # plan rows stored (negative: from the end)


def decision_record(res, checkpoint: Path, temperature: float) -> dict:
    """The JSON record of a ``SelectionResult`` (what the golden test compares)."""
    from safetensors import safe_open

    with safe_open(str(checkpoint / "model.safetensors"), "np") as f:
        digest = (f.metadata() or {}).get("sha256")
    plan = res.plan
    rows = [int(k) if k >= 0 else len(plan.q) + k for k in PLAN_SAMPLES] if plan is not None else []
    return {
        "checkpoint_sha256": digest,
        "temperature": temperature,
        "index": res.index,
        "abstained": res.abstained,
        "abstain_reason": None if res.abstain_reason is None else res.abstain_reason.value,
        "retimed": res.retimed,
        "dropped": sorted(res.dropped),
        "scores": [{"p_raw": s.p_raw, "p_aligned": s.p_aligned, "feasible": s.feasible, "reasons": list(s.reasons),
                    "terms": s.terms} for s in res.scores],
        "plan": None if plan is None else {"n_samples": len(plan.q), "duration": plan.duration,
                                           "rows": rows, "q": plan.q[rows].tolist()},
    }


def main() -> None:
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.candidates import Observation
    from policies.vla_sampler import VLALikeSampler
    from reranker.decision import DEFAULT_CHECKPOINT, Reranker

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT)
    ap.add_argument("--out", type=Path, default=GOLDEN)
    args = ap.parse_args()
    env = gym.make("TabletopPanda-v0").unwrapped
    obs, info = env.reset(seed=GOLDEN_SEED)
    cands = VLALikeSampler().sample(Observation.from_env(env, obs["pixels"]), N_CANDIDATES,
                                    np.random.default_rng([0, GOLDEN_SEED]))
    X = np.stack([c.trajectory for c in cands]) if len({len(c.trajectory) for c in cands}) == 1 else None
    q0 = env.joint_positions()
    env.close()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"image": obs["pixels"], "q_start": q0}
    arrays.update({f"candidate_{i:02d}": c.trajectory for i, c in enumerate(cands)} if X is None else {"candidates": X})
    np.savez_compressed(args.out.with_suffix(".npz"), **arrays)
    rr = Reranker.from_pretrained(args.checkpoint)
    res = rr.select(obs["pixels"], info["task"], [c.trajectory for c in cands], q_start=q0)
    record = {"seed": GOLDEN_SEED, "instruction": info["task"], "families": [c.family for c in cands],
              **decision_record(res, args.checkpoint, rr.temperature)}
    args.out.with_suffix(".json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"{args.out.with_suffix('.json')}: {info['task']!r}, winner {res.index} "
          f"({'abstained: ' + res.abstain_reason.value if res.abstained else cands[res.index].family}), "
          f"{res.n_infeasible} of {len(cands)} infeasible")


if __name__ == "__main__":
    main()
