"""Success-rate studies of the pipeline: selection strategy, N, and the scorer's model ablations.

Each study runs seeded episodes whose seeds start at ``EVAL_SEED_OFFSET`` (disjoint from the seeds
the dataset generator uses for training scenes), writes one CSV row per episode as it goes (so an
interrupted study resumes where it stopped), then a Markdown table and a plot with 95% Wilson
intervals:

    p_hat = k / n,  z = 1.96,
    centre = (p_hat + z^2 / 2n) / (1 + z^2 / n),
    half   = z / (1 + z^2 / n) * sqrt(p_hat (1 - p_hat) / n + z^2 / 4n^2).
"""

from __future__ import annotations

import csv
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from safetensors import safe_open
from tqdm import tqdm

from reranker.config_io import from_dict, read_yaml
from reranker.decision import DEFAULT_CHECKPOINT, Reranker, SelectConfig
from reranker.errors import InvalidInputError, ResumeError
from reranker.pipeline import NEEDS_RERANKER, STRATEGIES, Pipeline
from reranker.resources import config_path

EVAL_SEED_OFFSET = 1_000_000  # evaluation scenes; dataset scenes use smaller seeds
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion k / n (see the module docstring)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


@dataclass(frozen=True)
class StudyConfig:
    """One study: ``arms`` are (strategy, N, checkpoint) combinations run on the same episodes."""

    name: str
    episodes: int = 100
    seed: int = EVAL_SEED_OFFSET
    strategies: tuple[str, ...] = ("first", "random", "feasibility", "scorer", "reranker", "oracle")
    n_values: tuple[int, ...] = (16,)
    checkpoints: dict[str, str] = field(default_factory=dict)  # label -> checkpoint dir ("" = the shipped model)
    threshold: float = 0.5
    consensus_weight: float = 1.0  # SelectConfig.consensus_weight of the reranker arms (0: PMAP alone)
    check: str = "all"  # SelectConfig.check of the reranker arms ("ranked": lazily, in rank order)
    x_axis: str = "strategy"  # "strategy", "n" or "checkpoint": what the plot's x axis shows

    def __post_init__(self):
        bad = sorted(set(self.strategies) - set(STRATEGIES))
        if bad:
            raise InvalidInputError(f"unknown strategies {bad}; valid: {list(STRATEGIES)}")
        if self.episodes < 1 or any(n < 1 for n in self.n_values):
            raise InvalidInputError(f"episodes and every N must be >= 1; got {self.episodes}, {self.n_values}")
        if self.check not in ("all", "ranked"):
            raise InvalidInputError(f"check must be 'all' or 'ranked' (SelectConfig.check); got {self.check!r}")
        if self.x_axis not in ("strategy", "n", "checkpoint"):
            raise InvalidInputError(f"x_axis must be 'strategy', 'n' or 'checkpoint'; got {self.x_axis!r}")

    @classmethod
    def from_yaml(cls, path: str | Path) -> StudyConfig:
        """A file, or the name of a shipped study (``configs/ablations/strategy.yaml``, ``reranker.resources``)."""
        return from_dict(cls, read_yaml(config_path(path)))


FIELDS = ["arm", "checkpoint", "strategy", "n", "seed", "task_family", "success", "abstained", "failure_reason",
          "n_infeasible", "chosen_family", "p_chosen", "t_sampling", "t_feasibility", "t_scoring", "t_timing",
          "t_execution"]


def run_study(cfg: StudyConfig, out_dir: str | Path, *, progress: bool = True) -> Path:
    """Run (or resume) ``cfg``; returns the output folder with results.csv, results.md and results.png."""
    # the simulation (gymnasium, MuJoCo) is imported when a study runs: the summaries and plots need none
    import gymnasium as gym

    import envs  # noqa: F401
    from policies.vla_sampler import VLALikeSampler

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    checkpoints = cfg.checkpoints or {"shipped": ""}
    csv_path = out / "results.csv"
    identity = study_identity(cfg, {k: Path(v) if v else DEFAULT_CHECKPOINT for k, v in checkpoints.items()})
    id_path = out / STUDY_FILE
    done = set()
    if csv_path.exists():
        recorded = json.loads(id_path.read_text()) if id_path.is_file() else None
        if recorded != identity:
            raise ResumeError(
                f"{out} holds results of another study or scorer (recorded: {recorded}; now: {identity}); "
                "resuming would mix them: pass another --out, or delete the folder to start again")
        with open(csv_path) as f:
            done = {(r["arm"], int(r["seed"])) for r in csv.DictReader(f)}
    id_path.write_text(json.dumps(identity, indent=2))
    (out / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=2))
    env = gym.make("TabletopPanda-v0")
    new = not csv_path.exists()
    with open(csv_path, "a", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        if new:
            writer.writeheader()
        for label, ck in checkpoints.items():
            needs_scorer = any(s in NEEDS_RERANKER for s in cfg.strategies)
            rr = Reranker.from_pretrained(Path(ck) if ck else DEFAULT_CHECKPOINT) if needs_scorer else None
            if rr is not None:
                rr.config = SelectConfig(threshold=cfg.threshold, temperature=rr.config.temperature,
                                         consensus_weight=cfg.consensus_weight, check=cfg.check)
            pipe = Pipeline(VLALikeSampler(), rr)
            arms = [(s, n) for n in cfg.n_values for s in cfg.strategies]
            todo = [(s, n, cfg.seed + i) for s, n in arms for i in range(cfg.episodes)
                    if (_arm(label, s, n), cfg.seed + i) not in done]
            for s, n, seed in tqdm(todo, desc=f"{cfg.name}/{label}", disable=not progress):
                r = pipe.run(env, seed, n, s).result
                t = r.timings
                writer.writerow({"arm": _arm(label, s, n), "checkpoint": label, "strategy": s, "n": n, "seed": seed,
                                 "task_family": r.task_family, "success": int(r.success),
                                 "abstained": int(r.abstained), "failure_reason": r.failure_reason,
                                 "n_infeasible": r.n_infeasible, "chosen_family": r.chosen_family or "",
                                 "p_chosen": "" if r.p_chosen is None else f"{r.p_chosen:.4f}",
                                 **{f"t_{k}": f"{t.get(k, 0.0):.5f}" for k in
                                    ("sampling", "feasibility", "scoring", "timing", "execution")}})
                f.flush()
    env.close()
    summarize(out, cfg)
    return out


STUDY_FILE = "study.json"


def study_identity(cfg, checkpoints: dict[str, Path]) -> dict:
    """What a study's results depend on besides its seeds: the config (without the episode count, so that a study
    can be extended) and each scorer checkpoint's digest (format 2: weights, config and calibration)."""
    digests = {}
    for label, path in checkpoints.items():
        f = path / "model.safetensors" if path.is_dir() else path
        with safe_open(str(f), "np") as st:
            digests[label] = (st.metadata() or {}).get("sha256", "")
    study = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "episodes"}
    return {"study": json.loads(json.dumps(study)), "checkpoints": digests}


def _arm(label: str, strategy: str, n: int) -> str:
    return f"{label}/{strategy}/N={n}"


def summarize(out: str | Path, cfg: StudyConfig) -> list[dict]:
    """Aggregate results.csv into results.md (table) and results.png (plot with Wilson 95% CIs)."""
    out = Path(out)
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    arms: dict[str, list[dict]] = {}
    for r in rows:
        arms.setdefault(r["arm"], []).append(r)
    table = []
    for arm, rs in arms.items():
        k, n = sum(int(r["success"]) for r in rs), len(rs)
        lo, hi = wilson_interval(k, n)
        times = {key: float(np.mean([float(r[f"t_{key}"]) for r in rs]))
                 for key in ("sampling", "feasibility", "scoring", "timing", "execution")}
        table.append({"arm": arm, "checkpoint": rs[0]["checkpoint"], "strategy": rs[0]["strategy"],
                      "n": int(rs[0]["n"]), "episodes": n, "successes": k, "rate": k / n, "ci_low": lo,
                      "ci_high": hi, "abstained": sum(int(r["abstained"]) for r in rs), **times})
    lines = [f"# Study `{cfg.name}`", "",
             f"Episodes per arm: {cfg.episodes}, seeds {cfg.seed}..{cfg.seed + cfg.episodes - 1} (disjoint from "
             "the training scenes); 95% Wilson intervals.", "",
             "| checkpoint | strategy | N | success | rate | 95% CI | abstained | t_feas [ms] | t_score [ms] | "
             "t_timing [ms] | t_exec [s] |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['checkpoint']} | {t['strategy']} | {t['n']} | {t['successes']}/{t['episodes']} | "
                     f"{100 * t['rate']:.1f}% | [{100 * t['ci_low']:.1f}, {100 * t['ci_high']:.1f}] | "
                     f"{t['abstained']} | {1000 * t['feasibility']:.1f} | {1000 * t['scoring']:.1f} | "
                     f"{1000 * t['timing']:.1f} | {t['execution']:.2f} |")
    (out / "results.md").write_text("\n".join(lines) + "\n")
    _plot(table, cfg, out / "results.png")
    return table


def _plot(table: list[dict], cfg: StudyConfig, path: Path) -> list[str]:
    """The study's plot: success rate [%] with 95% Wilson intervals, each bar (or point) labelled with its rate
    and k/n, the candidate count N in the title or on the x axis. Returns the value labels drawn."""
    # matplotlib is imported where it is used (ARCHITECTURE.md)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    labels = []
    if cfg.x_axis == "n":
        for s in cfg.strategies:
            pts = sorted((t["n"], t) for t in table if t["strategy"] == s)
            if not pts:
                continue
            x = [p[0] for p in pts]
            y = np.array([p[1]["rate"] for p in pts])
            err = np.clip([[p[1]["rate"] - p[1]["ci_low"], p[1]["ci_high"] - p[1]["rate"]] for p in pts], 0, None).T
            ax.errorbar(x, 100 * y, yerr=100 * err, marker="o", capsize=3, label=s)
        ax.set_xscale("log", base=2)
        ax.set_xticks(sorted({t["n"] for t in table}), [str(n) for n in sorted({t["n"] for t in table})])
        ax.set_xlabel("N candidates per decision")
        ax.legend(fontsize=8)
        title = f"{cfg.name}: {cfg.episodes} episodes per point"
    else:
        names = [t["strategy"] if cfg.x_axis == "strategy" else t["checkpoint"] for t in table]
        labels = bar_chart(ax, names, [t["successes"] for t in table], [t["episodes"] for t in table])
        ns = sorted({t["n"] for t in table})
        title = f"{cfg.name}: N = {', '.join(map(str, ns))} candidates, {cfg.episodes} episodes per bar"
    ax.set_ylabel("success rate [%] (95% Wilson CI)")
    ax.set_ylim(0, 122)
    ax.set_yticks(range(0, 101, 20))
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return labels


def bar_chart(ax, names: list[str], successes: list[int], episodes: list[int]) -> list[str]:
    """Success-rate bars [%] with Wilson 95% intervals on ``ax``, each labelled "rate% (k/n)"; returns the labels."""
    rate = np.array([k / n for k, n in zip(successes, episodes, strict=True)])
    ci = np.array([wilson_interval(k, n) for k, n in zip(successes, episodes, strict=True)])
    err = np.clip(np.stack([rate - ci[:, 0], ci[:, 1] - rate]), 0, None)  # (2, bars); rounding
    ax.bar(range(len(names)), 100 * rate, yerr=100 * err, capsize=4, color="#4c72b0")
    labels = [f"{100 * r:.0f}% ({k}/{n})" for r, k, n in zip(rate, successes, episodes, strict=True)]
    for x, (r, k, n), top in zip(range(len(names)), zip(rate, successes, episodes, strict=True), ci[:, 1], strict=True):
        ax.text(x, 100 * top + 2, f"{100 * r:.0f}%\n{k}/{n}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(names)), names, rotation=20, ha="right", fontsize=8)
    return labels


def plot_accuracy_and_success(names: list[str], accuracy: list[float], successes: list[int], episodes: list[int],
                              path: str | Path, title: str) -> list[str]:
    """Two panels per variant: test accuracy [%] and pipeline success rate [%] (Wilson 95%), every bar labelled.
    The accuracy panel is what tells variants apart when their success rates are all equal. Returns the labels."""
    # matplotlib is imported where it is used (ARCHITECTURE.md)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4), dpi=120)
    bars = a1.bar(range(len(names)), [100 * a for a in accuracy], color="#55a868")
    acc_labels = [f"{100 * a:.1f}%" for a in accuracy]
    a1.bar_label(bars, labels=acc_labels, padding=2, fontsize=7)
    a1.set_xticks(range(len(names)), names, rotation=20, ha="right", fontsize=8)
    lo = max(0.0, 100 * min(accuracy) - 15)
    a1.set_ylim(lo, min(100.0, 100 * max(accuracy) + 8))
    a1.set_ylabel("test accuracy [%]")
    a1.set_title("classifier: test accuracy", fontsize=10)
    labels = bar_chart(a2, names, successes, episodes)
    a2.set_ylim(0, 122)
    a2.set_yticks(range(0, 101, 20))
    a2.set_ylabel("success rate [%] (95% Wilson CI)")
    a2.set_title("pipeline: success rate", fontsize=10)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return acc_labels + labels
