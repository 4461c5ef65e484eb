"""Figures of a PMAP dataset: label balance, success rate per candidate family, and the cases where
the feasibility checker's verdict and the executed outcome disagree.

A disagreement is one of:
- ``infeasible_but_succeeded``: the checker rejected the plan, yet it executed and succeeded (a false
  alarm of the checker, or an executor that accepts what it should not);
- ``feasible_but_kinematic_failure``: the checker accepted the plan, yet the executor refused it
  (``infeasible``: IK or timing) or the robot hit the table (``collision``): a miss of the checker.
Both are bugs in one of the two; ``checker_infeasible_other_failure`` (rejected, executed, failed
for a non-kinematic reason) is listed for information only.
"""

from __future__ import annotations

from collections import Counter, defaultdict

KINEMATIC_FAILURES = ("infeasible", "collision")


def figures(episodes: list[dict]) -> dict:
    """``episodes``: dicts with label, candidate_family, feasible, failure_reason (``pmap_episodes.jsonl``).

    The balance counts every sample; the per-family success rates and the disagreements count only the
    samples under the scene's own instruction (a hindsight relabel re-uses an execution already counted).
    """
    n = len(episodes)
    pos = sum(e["label"] for e in episodes)
    n_hindsight = sum(bool(e.get("hindsight")) for e in episodes)
    hindsight_pos = sum(e["label"] for e in episodes if e.get("hindsight"))
    episodes = [e for e in episodes if not e.get("hindsight")]
    fam: dict[str, list[int]] = defaultdict(list)
    reasons: dict[str, Counter] = defaultdict(Counter)
    for e in episodes:
        fam[e["candidate_family"]].append(e["label"])
        reasons[e["candidate_family"]][e["failure_reason"]] += 1
    dis = Counter()
    examples: dict[str, list] = defaultdict(list)
    for e in episodes:
        kind = None
        if not e["feasible"] and e["label"] == 1:
            kind = "infeasible_but_succeeded"
        elif e["feasible"] and e["failure_reason"] in KINEMATIC_FAILURES:
            kind = "feasible_but_kinematic_failure"
        elif not e["feasible"] and e["failure_reason"] not in KINEMATIC_FAILURES:
            kind = "checker_infeasible_other_failure"
        if kind:
            dis[kind] += 1
            if len(examples[kind]) < 5:
                examples[kind].append((e.get("scene_seed"), e["candidate_family"], e["failure_reason"],
                                       e.get("feasibility_reasons")))
    return {"n": n, "positives": pos, "positive_fraction": pos / n if n else float("nan"),
            "hindsight": n_hindsight, "hindsight_positives": hindsight_pos,
            "families": {f: (len(v), sum(v) / len(v)) for f, v in sorted(fam.items())},
            "failure_reasons": {f: dict(c) for f, c in reasons.items()},
            "disagreements": dict(dis), "disagreement_examples": dict(examples),
            "task_families": dict(Counter(e["task_family"] for e in episodes))}


def markdown(fig: dict, title: str = "PMAP dataset") -> str:
    lines = [f"### {title}", "", f"- samples: {fig['n']}, label 1: {fig['positives']} "
             f"({100 * fig['positive_fraction']:.1f} %)",
             f"- hindsight relabels among them: {fig.get('hindsight', 0)} ({fig.get('hindsight_positives', 0)} label 1); "
             "the rows below count the scene's own instruction only",
             f"- task families: {fig['task_families']}", "",
             "| candidate family | samples | success rate | outcomes |", "|---|---|---|---|"]
    for f, (k, rate) in fig["families"].items():
        outs = ", ".join(f"{r} {c}" for r, c in sorted(fig["failure_reasons"][f].items(), key=lambda t: -t[1]))
        lines.append(f"| {f} | {k} | {100 * rate:.0f} % | {outs} |")
    lines += ["", "Feasibility checker vs executed outcome:", ""]
    for kind in ("infeasible_but_succeeded", "feasible_but_kinematic_failure", "checker_infeasible_other_failure"):
        lines.append(f"- {kind}: {fig['disagreements'].get(kind, 0)}"
                     + (f" (e.g. {fig['disagreement_examples'][kind][:3]})" if kind in fig["disagreement_examples"] else ""))
    return "\n".join(lines) + "\n"
