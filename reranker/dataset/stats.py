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
    samples under the scene's own instruction in the scene itself (a hindsight relabel re-uses an
    execution already counted; an image twin's is counted apart: ``twin``). ``same_category``: samples whose
    target shares its category with another object of the scene (a can beside another can).
    """
    n = len(episodes)
    pos = sum(e["label"] for e in episodes)
    n_hindsight = sum(bool(e.get("hindsight")) for e in episodes)
    hindsight_pos = sum(e["label"] for e in episodes if e.get("hindsight"))
    twins = [e for e in episodes if e.get("twin")]
    same_category = sum(_same_category(e) for e in episodes)
    episodes = [e for e in episodes if not e.get("hindsight") and not e.get("twin")]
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
            "twin": len(twins), "twin_positives": sum(e["label"] for e in twins),
            "twin_swaps": dict(Counter("target" if e["target"] in (e.get("swap") or ()) else "reference"
                                       for e in twins)),
            "same_category": same_category,
            "families": {f: (len(v), sum(v) / len(v)) for f, v in sorted(fam.items())},
            "failure_reasons": {f: dict(c) for f, c in reasons.items()},
            "disagreements": dict(dis), "disagreement_examples": dict(examples),
            "task_families": dict(Counter(e["task_family"] for e in episodes))}


def _same_category(e: dict) -> bool:
    cats = [o["category"] for o in e.get("objects", []) if o["name"] == e.get("target")]
    return bool(cats) and sum(o["category"] == cats[0] for o in e["objects"]) >= 2


def markdown(fig: dict, title: str = "PMAP dataset") -> str:
    lines = [f"### {title}", "", f"- samples: {fig['n']}, label 1: {fig['positives']} "
             f"({100 * fig['positive_fraction']:.1f} %)",
             f"- hindsight relabels among them: {fig.get('hindsight', 0)} ({fig.get('hindsight_positives', 0)} label "
             "1); the rows below count the scene's own instruction only",
             f"- image twins among them (same instruction and trajectory, two objects of a category traded "
             f"places, labelled by executing there): {fig.get('twin', 0)} ({fig.get('twin_positives', 0)} label 1; "
             f"swapped: {fig.get('twin_swaps', {})})",
             f"- samples whose target has a same-category object in its scene: {fig.get('same_category', 0)} "
             f"({100 * fig.get('same_category', 0) / max(fig['n'], 1):.1f} %)",
             f"- task families: {fig['task_families']}", "",
             "| candidate family | samples | success rate | outcomes |", "|---|---|---|---|"]
    for f, (k, rate) in fig["families"].items():
        outs = ", ".join(f"{r} {c}" for r, c in sorted(fig["failure_reasons"][f].items(), key=lambda t: -t[1]))
        lines.append(f"| {f} | {k} | {100 * rate:.0f} % | {outs} |")
    lines += ["", "Feasibility checker vs executed outcome:", ""]
    for kind in ("infeasible_but_succeeded", "feasible_but_kinematic_failure", "checker_infeasible_other_failure"):
        lines.append(f"- {kind}: {fig['disagreements'].get(kind, 0)}"
                     + (f" (e.g. {fig['disagreement_examples'][kind][:3]})" if kind in fig["disagreement_examples"]
                        else ""))
    return "\n".join(lines) + "\n"
