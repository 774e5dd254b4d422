"""The claims answered from the ablation summary (`ablation.summarize` rows).

Each claim is a quantity per (scene, preset) cell: a metric of the "ours" runs, or the paired
per-seed difference of two variants (or two corridor radii) on the same scene and seed. Per
cell: the mean with its 95 % Student-t interval over seeds, the two-sided t-test p-value against
zero, the effect size d_z (mean / sd) and the smallest effect the cell's seeds could detect
(80 % power at the family's strictest Holm level). The cells of one claim are one family:
their p-values are Holm–Bonferroni adjusted. The verdict is "holds" when the adjusted p-value is
below 0.05 and the mean points the claimed way, "reversed" when it is below 0.05 the other way,
"deterministic" when every seed gives the same value (no spread is known, so nothing is shown,
however large the mean), and "not shown" otherwise (or with fewer than two seeds). Primary
claims are the endpoints declared in docs/ablation.md before the sweep.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from drake_riskview.evaluation.ablation import interval_text, radii_of
from drake_riskview.evaluation.stats import CI_LEVEL, holm, paired_test
from drake_riskview.evaluation.tables import markdown_table
from drake_riskview.evaluation.variants import Variant, baseline_pairs

ALPHA = 1.0 - CI_LEVEL  # the family-wise error rate of each claim


class Verdict(enum.Enum):
    HOLDS = "holds"
    REVERSED = "reversed"
    DETERMINISTIC = "deterministic"
    NOT_SHOWN = "not shown"


@dataclass(frozen=True)
class Claim:
    """A claim: `metric` of `subject` (``versus`` None), or the subject's `metric` minus
    `versus`'s `metric_b` per seed; `direction` +1 when the claim says the quantity is positive,
    −1 when negative; `primary`: a declared primary endpoint."""

    name: str
    label: str
    metric: str
    versus: Variant | None = None
    metric_b: str = ""
    direction: int = 1
    primary: bool = False
    subject: Variant = Variant.OURS


PRIMARY = (  # the declared primary endpoints (docs/ablation.md): (name, label, metric), lower is better
    ("surface missed near the path", "true surface missed (fraction)", "gt_surface_missed_frac"),
    ("false-safe cells", "false-safe rate", "gt_false_safe_rate"),
    ("risk error near the path", "risk error, mean abs(α − true clearance) (m)", "gt_alpha_mae_m"),
)


def _nbv(name: str, label: str, metric: str, direction: int, primary: bool = False) -> Claim:
    return Claim(f"NBV better than nominal: {name}", f"{label}, ours − nominal", metric, Variant.NOMINAL,
                 metric, direction, primary)


def policy_claims(variants) -> list[Claim]:
    """For each NBV variant other than ours among `variants` (names) whose baseline
    (`variants.BASELINE`) is there too: the primary endpoints and the wall time against it."""
    out = []
    for v, base in baseline_pairs(variants):
        if v is Variant.OURS:
            continue
        vs = f"{v.value} − {base.value}"
        out += [Claim(f"{v.value} better than {base.value}: {name}", f"{label}, {vs}", metric, base,
                      metric, -1, True, v) for name, label, metric in PRIMARY]
        out.append(Claim(f"{v.value} costs more time than {base.value}", f"wall time (s), {vs}",
                         "wall_time_s", base, "wall_time_s", 1, False, v))
    return out


def claims(radii: list[str], variants=()) -> list[Claim]:
    """The claims; the quality claims at the smallest and largest corridor radius of `radii`
    (metres, as the summary's keys); the capture-policy and objective claims of `variants`
    (`policy_claims`)."""
    out = [
        *(_nbv(name, label, metric, -1, True) for name, label, metric in PRIMARY),
        _nbv("floaters", "floater fraction", "gt_floater_frac", -1),
        _nbv("clearance", "true min clearance (m)", "true_min_clearance_m", 1),
        _nbv("regret", "length vs the oracle (%)", "regret_length_pct", -1),
        _nbv("safety on its own map", "AV@R mean (m)", "avar_mean_m", 1),
        Claim("longer than shortest", "Δ length vs shortest via the waypoints (%)", "length_vs_shortest_pct"),
        Claim("safer than shortest", "Δ AV@R mean vs shortest (%)", "safety_vs_shortest_pct"),
    ]
    near, far = (min(radii, key=float), max(radii, key=float)) if radii else (None, None)
    if near is not None:
        out.append(_nbv("quality near the path", f"PSNR R={near} m (dB)", f"psnr_R{near}", 1))
    if near is not None and far != near:
        out.append(Claim("quality falls with R", f"PSNR R={near} m − R={far} m, ours (dB)",
                         f"psnr_R{near}", Variant.OURS, f"psnr_R{far}"))
    return out + policy_claims(variants)


def _seed_values(row: dict, metric: str) -> dict[int, float]:
    m = row["metrics"].get(metric) or {"values": [None] * len(row["seeds"])}
    return {s: v for s, v in zip(row["seeds"], m["values"]) if v is not None}


def _claim_values(claim: Claim, ours: dict, other: dict) -> list[float]:
    """The per-seed values of `claim` in one cell (paired differences over the common seeds)."""
    a = _seed_values(ours, claim.metric)
    if claim.versus is None:
        return [a[s] for s in sorted(a)]
    b = _seed_values(other, claim.metric_b)
    return [a[s] - b[s] for s in sorted(a) if s in b]


def _rows(cells: list[dict], variant: Variant) -> dict[tuple, dict]:
    return {(c["scene"], c["preset"]): c for c in cells if c["variant"] == variant.value}


def verdict(row: dict, direction: int) -> Verdict:
    """The verdict of one claim row (`paired_test` plus ``p_holm``; see the module docstring)."""
    if row["n"] < 2 or row["mean"] is None:
        return Verdict.NOT_SHOWN
    if row["deterministic"]:
        return Verdict.DETERMINISTIC
    if row["p_holm"] is None or row["p_holm"] >= ALPHA:
        return Verdict.NOT_SHOWN
    return Verdict.HOLDS if direction * row["mean"] > 0 else Verdict.REVERSED


def _family(claim: Claim, cells: list[dict]) -> list[dict]:
    """The rows of one claim, one per (scene, preset) that has the runs it compares."""
    ours, other = _rows(cells, claim.subject), _rows(cells, claim.versus or claim.subject)
    keys = [k for k in ours if k in other]
    values = [_claim_values(claim, ours[k], other[k]) for k in keys]
    tests = [paired_test(v, alpha=ALPHA, family=len(keys)) for v in values]
    p_holm = holm([t["p_value"] for t in tests])
    rows = []
    for (scene, preset), t, ph in zip(keys, tests, p_holm):
        row = {"claim": claim.name, "scene": scene, "preset": preset, "quantity": claim.label,
               "metric": claim.metric, "primary": claim.primary, "subject": claim.subject.value,
               "versus": None if claim.versus is None else claim.versus.value,
               "sensing": ours[(scene, preset)].get("sensing"), **t, "p_holm": ph}
        rows.append({**row, "verdict": verdict(row, claim.direction).value})
    return rows


def claim_rows(cells: list[dict]) -> list[dict]:
    """One row per (claim, scene, preset) where the "ours" runs (and the compared variant) exist."""
    return [row for claim in all_claims(cells) for row in _family(claim, cells)]


def all_claims(cells: list[dict]) -> list[Claim]:
    """The claims the summary's cells can answer (their radii and variants)."""
    return claims(radii_of(cells), dict.fromkeys(c["variant"] for c in cells))


def _paragraph(claim: str, rows: list[dict]) -> str:
    by = {v: [f"{r['scene']} ({r['preset']})" for r in rows if r["verdict"] == v.value] for v in Verdict}
    text = (f"**{claim}.** Over {len(rows)} scene/preset cells (Holm-adjusted at {ALPHA:.2f}) it holds "
            f"in {len(by[Verdict.HOLDS])}, the opposite holds in {len(by[Verdict.REVERSED])}, every "
            f"seed gave the same value in {len(by[Verdict.DETERMINISTIC])} and it is not shown in "
            f"{len(by[Verdict.NOT_SHOWN])}.")
    for v, what in ((Verdict.HOLDS, "It holds in"), (Verdict.REVERSED, "The opposite holds in"),
                    (Verdict.DETERMINISTIC, "Deterministic in"), (Verdict.NOT_SHOWN, "It is not shown in")):
        if by[v]:
            text += f" {what}: {', '.join(by[v])}."
    return text


def _fmt_p(p) -> str:
    return "n/a" if p is None else f"{p:.2g}"


def _table_row(r: dict) -> dict:
    return {"claim": r["claim"] + (" (primary)" if r["primary"] else ""), "scene": r["scene"],
            "preset": r["preset"], "quantity": r["quantity"],
            f"mean [{CI_LEVEL:.0%} CI]": interval_text(r, signed=True), "seeds": r["n"],
            "p": _fmt_p(r["p_value"]), "p (Holm)": _fmt_p(r["p_holm"]),
            "d_z": "n/a" if r["effect_size"] is None else f"{r['effect_size']:+.2f}",
            "detectable effect": "n/a" if r["mde"] is None else f"{r['mde']:.3g}",
            "verdict": r["verdict"]}


def claims_markdown(cells: list[dict], *, title: str) -> str:
    """claims.md: the table of every claim row, then one plain paragraph per claim."""
    rows = claim_rows(cells)
    lines = [f"# Claims: {title}\n", __doc__.split("\n\n", 1)[1].strip() + "\n",
             markdown_table([_table_row(r) for r in rows])]
    for claim in dict.fromkeys(c.name for c in all_claims(cells)):
        sel = [r for r in rows if r["claim"] == claim]
        lines += [_paragraph(claim, sel) if sel else f"**{claim}.** No runs to answer it.", ""]
    return "\n".join(lines)
