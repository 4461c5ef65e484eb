"""Peak memory of decisions at the largest supported batch: ``python -m reranker.robustness.memory N T [N T ...]``.

Run in a process of its own (the peak resident set size, ``VmHWM``, only grows): it loads the
reranker, makes a warm-up decision, then one decision per ``N T`` pair over ``N`` candidates of ``T``
waypoints (the scripted expert's plan for scene seed 3, resampled to ``T`` and perturbed with a seeded
generator), and prints one JSON line: the peak RSS before and after the decisions [MiB] and the increase
(with several pairs, the largest increase of any of them over the loaded reranker), and each decision's time.
``MEMORY_BOUND_MIB`` is the bound the README states and ``tests/test_robustness_fuzz.py`` checks at the
corners of the supported range: (256, 256) and (16, 4096).
"""

from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np

from policies.candidates import PerturbationConfig, perturb_plan
from reranker.decision import DEFAULT_CHECKPOINT, Reranker, SelectConfig
from reranker.trajectory import resample

MEMORY_BOUND_MIB = 512  # [MiB] a decision's peak above the loaded reranker's, anywhere in the supported range


def peak_rss_mib() -> float:
    """This process's peak resident set size [MiB]: Linux's ``VmHWM`` (``ru_maxrss`` would carry over the
    peak of the process that forked and exec'd this one, e.g. a long test session)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def measure(pairs: list[tuple[int, int]], checkpoint: str | None = None, scorer_process: bool = False) -> dict:
    # the simulation is imported when measuring: tests/test_robustness_fuzz.py reads MEMORY_BOUND_MIB without it
    import gymnasium as gym

    import envs  # noqa: F401 - registers the ids
    from policies.scripted_expert import ScriptedExpert

    env = gym.make("TabletopPanda-PickPlace-v0")
    obs, info = env.reset(seed=3)
    plan = ScriptedExpert().plan(env).data
    q0 = env.unwrapped.joint_positions()
    env.close()
    rng = np.random.default_rng(0)
    batches = [np.stack([perturb_plan(resample(plan, t), rng, PerturbationConfig()) for _ in range(n)])
               for n, t in pairs]  # (N, T, 8) each
    rr = Reranker.from_pretrained(checkpoint or DEFAULT_CHECKPOINT,
                                  config=SelectConfig(scorer_process=scorer_process, temperature=1.0))
    rr.select(obs["pixels"], info["task"], batches[0][:2, :64], q_start=q0)  # warm-up: every lazy import
    before = peak_rss_mib()
    runs = []
    for (n, t), cands in zip(pairs, batches, strict=True):
        t0 = time.perf_counter()
        res = rr.select(obs["pixels"], info["task"], cands, q_start=q0)
        runs.append({"N": n, "T": t, "seconds": round(time.perf_counter() - t0, 3),
                     "timings": {k: round(v, 3) for k, v in res.timings.items()}, "summary": repr(res)})
    after = peak_rss_mib()
    rr.close()
    return {"pairs": [list(p) for p in pairs], "peak_rss_before_mib": round(before, 1),
            "peak_rss_after_mib": round(after, 1), "increase_mib": round(after - before, 1), "decisions": runs}


if __name__ == "__main__":
    args = sys.argv[1:]
    checkpoint = args.pop() if len(args) % 2 else None
    print(json.dumps(measure([(int(a), int(b)) for a, b in zip(args[::2], args[1::2], strict=True)], checkpoint)))
