"""Dataset generation benchmark: throughput (process pool and Ray), label balance, per-family success,
feasibility/execution disagreements -> ``benchmarks/results/dataset.md``.

Run: ``.venv/bin/python benchmarks/bench_dataset.py [--config configs/dataset/medium.yaml] [--ray-size 40]``
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

from reranker.dataset.config import DatasetConfig
from reranker.dataset.generate import generate
from reranker.dataset.lerobot_io import read_episode_meta
from reranker.dataset.stats import figures, markdown
from reranker.reports import default_report, write_report


def timed(cfg: DatasetConfig, out: Path) -> tuple[float, dict]:
    """Wall time of a whole run: simulation, selection and writing (which overlaps the simulation)."""
    t0 = time.perf_counter()
    s = generate(cfg, out, write=True, progress=False)
    return time.perf_counter() - t0, s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--config", default="configs/dataset/medium.yaml", help="dataset config (a file or a shipped name)")
    ap.add_argument("--ray-size", type=int, default=40, help="train samples of the Ray runs (0 skips them)")
    ap.add_argument("--workers", type=int, nargs="+", default=None,
                    help="worker counts to run each backend with, e.g. 1 2 3 to see where the scaling stops "
                         "(default: the config's)")
    ap.add_argument("--report", default=str(default_report("dataset")),
                    help="Markdown report file (benchmarks/results/dataset.md updates the tracked figures)")
    ap.add_argument("--work", default=None, help="work directory (kept on failure: a rerun resumes the cached scenes)")
    args = ap.parse_args(argv)
    cfg = DatasetConfig.from_yaml(args.config)
    counts = args.workers or [cfg.workers]
    tmp = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_dataset_"))
    rows, labels = [], {}
    runs = [("local processes", cfg)]
    if args.ray_size:
        runs.append(("ray (local cluster)", cfg.replace(backend="ray", sizes={"train": args.ray_size})))
    fig = None
    for name, base in runs:
        for w in counts:
            out = tmp / f"{base.backend}{w}"
            shutil.rmtree(out, ignore_errors=True)  # cached scenes would skew the timing
            wall, s = timed(base.replace(workers=w), out)
            eps = [m for split in base.splits for m in read_episode_meta(out / split)]
            labels[name, w] = sorted((str(m.get("split")), m.get("scene_seed"), m.get("candidate_index"),
                                      str(m.get("task")), m.get("label")) for m in eps)
            if fig is None:
                fig = figures(eps)
            rows.append((name, w, sum(s["samples"].values()), s["simulated"], wall))
            shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    same = {name: len({tuple(v) for (n, _), v in labels.items() if n == name}) == 1 for name, _ in runs}
    lines = ["# Dataset generation", "",
             f"Command: `.venv/bin/python benchmarks/bench_dataset.py --config {args.config} --ray-size "
             f"{args.ray_size}" + (f" --workers {' '.join(map(str, counts))}`" if args.workers else "`"),
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared with other jobs: "
             f"load average {os.getloadavg()[0]:.1f} at the end), Python {sys.version.split()[0]}", "",
             f"{cfg.candidates_per_scene} candidates per scene, every candidate executed; wall time of the whole "
             "run (workers' start, simulation, and the LeRobotDataset writing, which overlaps the simulation).", "",
             "| backend | workers | samples | scenes simulated | wall [s] | samples/s | speed-up vs its first row |",
             "|---|---|---|---|---|---|---|"]
    first: dict[str, float] = {}
    for name, w, n, sc, wall in rows:
        first.setdefault(name, n / wall)
        lines.append(f"| {name} | {w} | {n} | {sc} | {wall:.1f} | {n / wall:.2f} | {n / wall / first[name]:.2f}x |")
    if len(counts) > 1:
        lines += ["", "Same samples and labels at every worker count: " + ", ".join(
            f"{name} {'yes' if ok else 'NO'}" for name, ok in same.items()) + "."]
    full = sum(DatasetConfig().sizes.values())
    rate = max(n / wall for name, _, n, _, wall in rows if name == "local processes")
    lines += ["", f"Default size ({full} samples) at this config's best local rate: {full / rate / 60:.0f} min, an "
              "extrapolation only: the default config's samples cost another amount each (hindsight relabels, image "
              "twins) and its own run is timed in `dataset_default.md` (goal of issue 18: 8 min).", "",
              markdown(fig, title=f"Figures of the {args.config} run")]
    print("\n".join(lines))
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
