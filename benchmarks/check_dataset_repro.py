"""Rerun cached scenes of a generated dataset and compare every recorded field: is generation reproducible?

    .venv/bin/python benchmarks/check_dataset_repro.py --data data/pmap_sim [--indices 0:400] [--workers 2] \\
        [--report benchmarks/results/dataset_repro.md]

``reranker generate-dataset`` keeps every simulated scene in ``<data>/.work/scenes/<i>.npz`` together with the
config and the code version it was made with (``<data>/.work/run.json``). This script simulates the scenes of
``--indices`` again with the code and libraries installed now (``SceneWorker.run``, the generator's own
function) and compares the two records field by field: the image, the start state, each candidate's trajectory,
label, executor status, failure reason, duration, tracking error, the checker's verdict, reasons, first failing
waypoint and margins, the hindsight labels and the image twin (its image and labels). Only the wall times
(``timings``, ``exec_time_s``) are left out. Run it after a change meant to make generation faster ("same labels
on a fixed subset"), or on a fresh machine to check that its libraries give the dataset the card describes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time
from collections import Counter
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

SKIP = {"timings", "exec_time_s"}  # wall times: not part of what a scene record says
_WORKER = None


def flatten(obj, prefix: str = "") -> dict[str, object]:
    """``{dotted path: leaf}`` of a record (dataclasses, dicts, lists; arrays and scalars are leaves)."""
    if is_dataclass(obj):
        out: dict[str, object] = {}
        for f in fields(obj):
            if f.name not in SKIP:
                out.update(flatten(getattr(obj, f.name), f"{prefix}{f.name}."))
        return out
    if isinstance(obj, dict):
        out = {}
        for k in sorted(obj, key=str):
            out.update(flatten(obj[k], f"{prefix}{k}."))
        return out if obj else {prefix[:-1]: "{}"}
    if isinstance(obj, list | tuple) and not (obj and all(isinstance(x, int | float | str | bool) for x in obj)):
        out = {}
        for k, x in enumerate(obj):
            out.update(flatten(x, f"{prefix}{k}."))
        return out if obj else {prefix[:-1]: "[]"}
    return {prefix[:-1]: obj}


def same(a, b) -> bool:
    """Exact equality, NaN equal to NaN (an unmeasured tracking error is NaN in both)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and bool(
            np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (np.isnan(a) and np.isnan(b))
    return type(a) is type(b) and a == b


def field_kind(path: str) -> str:
    """A path without its list indices: ``candidates.2.label`` -> ``candidates.label``."""
    return ".".join(p for p in path.split(".") if not p.isdigit())


def compare(old, new) -> list[str]:
    """The paths whose values differ (or exist in one record only)."""
    a, b = flatten(old), flatten(new)
    return sorted(k for k in a.keys() | b.keys() if k not in a or k not in b or not same(a[k], b[k]))


def _init(data: str) -> None:
    global _WORKER
    from reranker.dataset.config import DatasetConfig
    from reranker.dataset.generate import SceneCache
    from reranker.dataset.worker import SceneWorker

    run = json.loads((Path(data) / ".work" / "run.json").read_text())
    config = DatasetConfig.from_dict(run["config"])
    _WORKER = (SceneCache(Path(data) / ".work"), SceneWorker(config))


def _check(index: int) -> tuple[int, list[str], dict[str, int]]:
    """(index, differing paths, label changes by kind) for one cached scene; an uncached one is skipped."""
    cache, worker = _WORKER
    if not cache.has(index):
        return index, ["<not cached>"], {}
    old, new = cache.load(index), worker.run(index)
    diffs = compare(old, new)
    labels = Counter()
    for c, d in zip(old.candidates, new.candidates, strict=False):
        labels["candidate labels"] += 1
        labels["candidate labels changed"] += int(c.label != d.label)
        for h, g in zip(c.hindsight, d.hindsight, strict=False):
            labels["hindsight labels"] += 1
            labels["hindsight labels changed"] += int(h.get("label") != g.get("label"))
    if old.twin is not None and new.twin is not None:
        labels["twin labels"] += len(old.twin.labels)
        labels["twin labels changed"] += sum(x != y for x, y in zip(old.twin.labels, new.twin.labels, strict=False))
    return index, diffs, dict(labels)


def parse_indices(spec: str, data: Path) -> list[int]:
    """``all``: every cached scene; ``START:STOP[:STEP]``; one index."""
    if spec == "all":
        return sorted(int(p.stem) for p in (data / ".work" / "scenes").glob("*.npz"))
    parts = [int(x) for x in spec.split(":")]
    if not 1 <= len(parts) <= 3:
        raise SystemExit(f"--indices must be START:STOP[:STEP] or one index; got {spec!r}")
    return [parts[0]] if len(parts) == 1 else list(range(*parts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data/pmap_sim"), help="a generated dataset folder")
    ap.add_argument("--indices", default="0:400", help="scene indices START:STOP[:STEP], or all (every cached scene)")
    ap.add_argument("--workers", type=int, default=2, help="processes")
    ap.add_argument("--report", type=Path, default=None, help="Markdown report (default: print only)")
    args = ap.parse_args()
    from reranker.dataset.generate import code_version

    run_file = args.data / ".work" / "run.json"
    if not run_file.is_file():
        raise SystemExit(f"{run_file} not found: --data must be a folder written by reranker generate-dataset")
    made_with = json.loads(run_file.read_text())["code"]
    now = code_version()
    indices = parse_indices(args.indices, args.data)
    t0, load0 = time.perf_counter(), os.getloadavg()
    results = []
    with mp.get_context("spawn").Pool(args.workers, initializer=_init, initargs=(str(args.data),)) as pool:
        for k, r in enumerate(pool.imap(_check, indices, chunksize=4)):
            results.append(r)
            if r[1] and r[1] != ["<not cached>"]:
                print(f"scene {r[0]}: {len(r[1])} fields differ, e.g. {r[1][:4]}", flush=True)
            if (k + 1) % 100 == 0:
                print(f"{k + 1}/{len(indices)} scenes", flush=True)
    wall = time.perf_counter() - t0
    checked = [r for r in results if r[1] != ["<not cached>"]]
    differing = [r for r in checked if r[1]]
    kinds = Counter(k for r in differing for k in {field_kind(p) for p in r[1]})
    labels: Counter = Counter()
    for r in checked:
        labels.update(r[2])
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor())
    lines = [
        "# Dataset generation: the cached scenes simulated again",
        "",
        f"Command: `.venv/bin/python benchmarks/check_dataset_repro.py --data {args.data} --indices {args.indices} "
        f"--workers {args.workers}`  ",
        f"Machine: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}; load average "
        f"{load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end; {wall:.0f} s.",
        "",
        f"- The cache was made with: source `{made_with['source_sha256']}`, libraries {made_with['libraries']}.",
        f"- Simulated again with: source `{now['source_sha256']}`, libraries {now['libraries']}.",
        "",
        f"**{len(checked) - len(differing)} of {len(checked)} scenes identical in every recorded field** "
        f"({len(results) - len(checked)} of the indices not cached: never needed by the generator).",
        "",
        "| labels | compared | changed |",
        "|---|---:|---:|",
    ]
    for name in ("candidate labels", "hindsight labels", "twin labels"):
        lines.append(f"| {name} | {labels[name]} | {labels[name + ' changed']} |")
    if kinds:
        lines += ["", "| field | scenes differing |", "|---|---:|"]
        lines += [f"| `{k}` | {v} |" for k, v in kinds.most_common()]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(text)


if __name__ == "__main__":
    main()
