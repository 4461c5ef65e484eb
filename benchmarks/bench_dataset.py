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
    ap.add_argument("--ray-size", type=int, default=40, help="train samples of the Ray run (0 skips it)")
    ap.add_argument("--report", default=str(default_report("dataset")),
                    help="Markdown report file (benchmarks/results/dataset.md updates the tracked figures)")
    ap.add_argument("--work", default=None, help="work directory (kept on failure: a rerun resumes the cached scenes)")
    args = ap.parse_args(argv)
    cfg = DatasetConfig.from_yaml(args.config)
    tmp = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_dataset_"))
    for d in ("local", "ray"):  # written splits are rewritten; cached scenes would skew the timing
        shutil.rmtree(tmp / d, ignore_errors=True)
    rows = []
    if True:
        wall, s = timed(cfg, tmp / "local")
        n = sum(s["samples"].values())
        rows.append(("local processes", cfg.workers, n, s["simulated"], wall))
        eps = [m for split in cfg.splits for m in read_episode_meta(tmp / "local" / split)]
        fig = figures(eps)
        if args.ray_size:
            rcfg = cfg.replace(backend="ray", sizes={"train": args.ray_size})
            wall_r, s_r = timed(rcfg, tmp / "ray")
            rows.append(("ray (local cluster)", rcfg.workers, sum(s_r["samples"].values()), s_r["simulated"], wall_r))
    shutil.rmtree(tmp, ignore_errors=True)
    lines = ["# Dataset generation", "",
             f"Command: `.venv/bin/python benchmarks/bench_dataset.py --config {args.config} --ray-size "
             f"{args.ray_size}`",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared with other jobs: "
             f"load average {os.getloadavg()[0]:.1f} at the end), Python {sys.version.split()[0]}", "",
             f"{cfg.candidates_per_scene} candidates per scene, every candidate executed; wall time of the whole "
             "run (workers' start, simulation, and the LeRobotDataset writing, which overlaps the simulation).", "",
             "| backend | workers | samples | scenes simulated | wall [s] | samples/s |", "|---|---|---|---|---|---|"]
    for name, w, n, sc, wall in rows:
        lines.append(f"| {name} | {w} | {n} | {sc} | {wall:.1f} | {n / wall:.2f} |")
    full = sum(DatasetConfig().sizes.values())
    rate = rows[0][2] / rows[0][4]
    lines += ["", f"Default size ({full} samples) at the local rate: {full / rate / 60:.0f} min "
              f"(goal: 20 min).", "", markdown(fig, title=f"Figures of the {args.config} run")]
    print("\n".join(lines))
    report = write_report(args.report, "\n".join(lines) + "\n")
    print(f"wrote {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
