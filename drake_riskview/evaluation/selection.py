"""The declared rule that picks the shipped NBV among the capture-policy and objective variants
(docs/ablation.md, "Declared before the NBV selection sweep"), applied to a summary.

For each NBV variant v with its baseline b (`variants.BASELINE`) in the summary, over the cells
of one preset:
- eligible when v's runs reach the goal at least as often as b's (summed over the cells) and
  v's summed wall time is at most `MAX_WALL_RATIO` × b's over the seeds both ran;
- scored by the scenes where a primary endpoint holds against b (Holm over each claim's cells,
  `claims.policy_claims`; for `ours`, the NBV-vs-nominal claims) minus the scenes where one is
  reversed.
The choice is the eligible variant with the highest score, ties to the lower wall-time ratio;
with none eligible it is `ours`, the shipped default as it stands.
"""

from __future__ import annotations

from drake_riskview.evaluation.claims import Verdict, claim_rows
from drake_riskview.evaluation.tables import markdown_table
from drake_riskview.evaluation.variants import Variant, baseline_pairs

MAX_WALL_RATIO = 1.25  # the most wall time a candidate may cost over its baseline


def wall_and_goals(cells: list[dict], v: Variant, b: Variant) -> tuple[float | None, int, int]:
    """(v's summed wall time / b's over the seeds both ran, v's goals, b's goals)."""
    by = {(c["scene"], c["variant"]): c for c in cells}
    wall_v = wall_b = 0.0
    goals_v = goals_b = 0
    for scene in dict.fromkeys(c["scene"] for c in cells):
        cv, cb = by.get((scene, v.value)), by.get((scene, b.value))
        if cv is None or cb is None:
            continue
        goals_v, goals_b = goals_v + cv["goal_reached"], goals_b + cb["goal_reached"]
        tv = dict(zip(cv["seeds"], cv["metrics"]["wall_time_s"]["values"]))
        tb = dict(zip(cb["seeds"], cb["metrics"]["wall_time_s"]["values"]))
        common = [s for s in tv if s in tb and tv[s] is not None and tb[s] is not None]
        wall_v += sum(tv[s] for s in common)
        wall_b += sum(tb[s] for s in common)
    return (wall_v / wall_b if wall_b > 0 else None), goals_v, goals_b


def primary_rows(rows: list[dict], v: Variant, b: Variant) -> list[dict]:
    """The claim rows of the primary endpoints of v against b."""
    return [r for r in rows if r["primary"] and r["subject"] == v.value and r["versus"] == b.value]


def scenes_with(rows: list[dict], v: Variant, b: Variant, verdict: Verdict) -> set[str]:
    """Scenes where a primary endpoint of v against b has `verdict`."""
    return {r["scene"] for r in primary_rows(rows, v, b) if r["verdict"] == verdict.value}


def candidates(cells: list[dict], preset: str = "default") -> list[dict]:
    """One row per NBV variant of the summary's `preset` cells that has its baseline: wall
    ratio, goals, scenes held / reversed, eligible, score."""
    cells = [c for c in cells if c["preset"] == preset]
    rows = claim_rows(cells)
    out = []
    for v, b in baseline_pairs(c["variant"] for c in cells):
        ratio, gv, gb = wall_and_goals(cells, v, b)
        held, rev = scenes_with(rows, v, b, Verdict.HOLDS), scenes_with(rows, v, b, Verdict.REVERSED)
        eligible = ratio is not None and ratio <= MAX_WALL_RATIO and gv >= gb
        out.append({"variant": v.value, "baseline": b.value, "wall_ratio": ratio, "goals": gv,
                    "baseline_goals": gb, "held": sorted(held), "reversed": sorted(rev),
                    "eligible": eligible, "score": len(held) - len(rev)})
    return out


def choose(rows: list[dict]) -> str:
    """The chosen variant's name (module docstring) from `candidates` rows."""
    ok = [r for r in rows if r["eligible"]]
    if not ok:
        return Variant.OURS.value
    return max(ok, key=lambda r: (r["score"], -r["wall_ratio"]))["variant"]


def selection_markdown(cells: list[dict], preset: str = "default") -> str:
    """The rule's table and its choice, or "" when the summary holds no candidate but `ours`."""
    rows = candidates(cells, preset)
    if not any(r["variant"] != Variant.OURS.value for r in rows):
        return ""
    table = [{"variant": r["variant"], "baseline": r["baseline"],
              "wall time vs baseline": "n/a" if r["wall_ratio"] is None else f"{r['wall_ratio']:.2f}x",
              "goals": f"{r['goals']} vs {r['baseline_goals']}",
              "scenes held": ", ".join(r["held"]) or "none",
              "scenes reversed": ", ".join(r["reversed"]) or "none",
              "eligible": "yes" if r["eligible"] else "no", "score": r["score"]} for r in rows]
    return "\n".join([
        f"## The shipped NBV by the declared rule ({preset} preset)\n", __doc__.split("\n\n", 1)[1].strip(),
        "", markdown_table(table), "", f"**Chosen: `{choose(rows)}`.**", ""])
