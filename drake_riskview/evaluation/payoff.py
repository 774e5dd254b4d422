"""Whether the shipped NBV pays, by the rule declared before the result sweep
(docs/ablation.md, "Declared before the realistic-sensing sweep" and "Declared before the NBV
selection sweep"), applied to a summary.

Per preset, `ours` against `nominal` on the claims.md verdicts (Holm over each claim's cells):
- counted scenes are the summary's scenes but those reported beside them (`BESIDE`: open_yard),
  and the rule reads only them;
- it pays when a primary endpoint holds in at least `MIN_SCENES_HELD` counted scenes, no
  counted scene has a primary endpoint reversed, ours stops at the goal at least as often as
  nominal, and its wall time is at most `selection.MAX_WALL_RATIO` × nominal's;
- with primary endpoints measured (two seeds or more) in fewer than `SCENES_DECLARED` counted
  scenes (a pilot; records from before the ruler) the rule cannot be met, and the verdict says so.
Every preset is judged; the rule was declared for `rgbd_realistic` sensing, and the table
names the sensing of its cells.
"""

from __future__ import annotations

from drake_riskview.evaluation.ablation import interval_text
from drake_riskview.evaluation.claims import PRIMARY, Verdict, claim_rows
from drake_riskview.evaluation.selection import MAX_WALL_RATIO, primary_rows, scenes_with, wall_and_goals
from drake_riskview.evaluation.tables import markdown_table
from drake_riskview.evaluation.variants import Variant

MIN_SCENES_HELD = 4  # counted scenes where a primary endpoint must hold
SCENES_DECLARED = 7  # the counted scenes the rule was declared over
BESIDE = ("open_yard",)  # scenes reported beside the counted ones, not counted


def payoff_rows(cells: list[dict], claims: list[dict] | None = None) -> list[dict]:
    """One row per preset whose cells hold both `ours` and `nominal`: the counted scenes, the
    scenes held / reversed (counted, and beside), goals, wall ratio, and the verdict; read on
    `claims`, the summary's claim rows (default `claim_rows(cells)`: Holm over each claim's
    cells in every preset, as claims.md)."""
    claims = claim_rows(cells) if claims is None else claims
    ours, nominal = Variant.OURS, Variant.NOMINAL
    beside = set(BESIDE)
    out = []
    for preset in dict.fromkeys(c["preset"] for c in cells):
        mine = [c for c in cells if c["preset"] == preset]
        have = {c["variant"] for c in mine}
        if ours.value not in have or nominal.value not in have:
            continue
        pr = [r for r in claims if r["preset"] == preset]
        held, rev = scenes_with(pr, ours, nominal, Verdict.HOLDS), scenes_with(pr, ours, nominal, Verdict.REVERSED)
        counted = sorted({c["scene"] for c in mine} - beside)
        measured = {r["scene"] for r in primary_rows(pr, ours, nominal) if r["n"] >= 2} & set(counted)
        ratio, goals, base_goals = wall_and_goals([c for c in mine if c["scene"] in counted], ours, nominal)
        row = {"preset": preset, "sensing": ", ".join(sorted({c["sensing"] for c in mine})),
               "counted": counted, "measured": sorted(measured),
               "held": sorted(held - beside), "reversed": sorted(rev - beside),
               "beside_held": sorted(held & beside), "beside_reversed": sorted(rev & beside),
               "goals": goals, "baseline_goals": base_goals, "wall_ratio": ratio}
        out.append({**row, "verdict": _verdict(row)})
    return out


def _verdict(row: dict) -> str:
    """"pays", "does not pay" (naming each unmet condition) or "cannot decide"."""
    if len(row["measured"]) < SCENES_DECLARED:
        return (f"cannot decide: primary endpoints measured in {len(row['measured'])} of the "
                f"{SCENES_DECLARED} scenes")
    unmet = []
    if len(row["held"]) < MIN_SCENES_HELD:
        unmet.append(f"a primary endpoint holds in {len(row['held'])} scenes (needs {MIN_SCENES_HELD})")
    if row["reversed"]:
        unmet.append(f"reversed in {', '.join(row['reversed'])}")
    if row["goals"] < row["baseline_goals"]:
        unmet.append(f"goals {row['goals']} < {row['baseline_goals']}")
    if row["wall_ratio"] is None or row["wall_ratio"] > MAX_WALL_RATIO:
        unmet.append("wall time n/a" if row["wall_ratio"] is None
                     else f"wall time {row['wall_ratio']:.2f}x > {MAX_WALL_RATIO}x")
    return "pays" if not unmet else "does not pay: " + "; ".join(unmet)


def primary_table(claims: list[dict]) -> list[dict]:
    """The primary endpoints at a glance: one row per (preset, scene) of ours against nominal,
    each endpoint as "mean [95 % CI] verdict" (ours − nominal) from the summary's claim rows."""
    by = {(r["preset"], r["scene"], r["metric"]): r
          for r in primary_rows(claims, Variant.OURS, Variant.NOMINAL)}
    out = []
    for preset, scene in dict.fromkeys((k[0], k[1]) for k in by):
        row = {"preset": preset, "scene": scene + (" (beside)" if scene in BESIDE else "")}
        for name, _, metric in PRIMARY:
            r = by.get((preset, scene, metric))
            row[name] = "n/a" if r is None else f"{interval_text(r, signed=True)} {r['verdict']}"
        out.append(row)
    return out


def payoff_markdown(cells: list[dict]) -> str:
    """The rule's table per preset and the primary endpoints at a glance, or "" when no preset
    holds both ours and nominal."""
    claims = claim_rows(cells)
    rows = payoff_rows(cells, claims)
    if not rows:
        return ""
    table = [{"preset": r["preset"], "sensing": r["sensing"],
              "scenes held": f"{len(r['held'])} of {len(r['counted'])}: {', '.join(r['held']) or 'none'}",
              "scenes reversed": ", ".join(r["reversed"]) or "none",
              "beside (held / reversed)": f"{', '.join(r['beside_held']) or 'none'} / "
                                          f"{', '.join(r['beside_reversed']) or 'none'}",
              "goals (stopped)": f"{r['goals']} vs {r['baseline_goals']}",
              "wall time vs nominal": "n/a" if r["wall_ratio"] is None else f"{r['wall_ratio']:.2f}x",
              "verdict": r["verdict"]} for r in rows]
    return "\n".join(["## Does the NBV pay? The declared rule\n", __doc__.split("\n\n", 1)[1].strip(),
                      "", markdown_table(table), "",
                      "The primary endpoints at a glance (ours − nominal, lower is better):", "",
                      markdown_table(primary_table(claims)), ""])
