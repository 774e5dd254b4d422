"""The closed-loop variants of an ablation: the loop with one part swapped.

A variant swaps the NBV rule that `cores.choose_view` calls (ours = `nbv.select_view`; nominal
heading, random yaw, the 36-bin sweep, global FisherRF: nbv's other view rules), overrides
settings, or both:
- plain A*: no proxy subgoals, δ = 0, so a segment is planned only once its reference goal is
  itself safe;
- the capture policies: `*_drive` also captures while driving (``loop.capture_while_driving``),
  `*_forward` adds the forward view after the NBV view at each waypoint (``loop.capture_forward``;
  with nominal heading that view is the NBV view, so "nominal" is its own forward twin);
- the objectives: `ours_coverage*` maximise the EIG plus the coverage term
  (``nbv.objective: fisher_coverage``).
`view_rule` is the one table of the view rules: the closed loop of each variant and the
re-scoring of views on the final map (rescore.py) both read it. `BASELINE` pairs each NBV
variant with the nominal-heading variant that captures the same way.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import itertools

from drake_riskview import nbv as nbv_mod
from drake_riskview.cores import LoopCores, choose_view
from drake_riskview.errors import ConfigError


class Variant(enum.Enum):
    OURS = "ours"
    NOMINAL = "nominal"
    RANDOM = "random"
    SWEEP36 = "sweep36"
    GLOBAL_FISHERRF = "global_fisherrf"
    PLAIN_ASTAR = "plain_astar"
    OURS_DRIVE = "ours_drive"
    OURS_FORWARD = "ours_forward"
    OURS_COVERAGE = "ours_coverage"
    OURS_COVERAGE_DRIVE = "ours_coverage_drive"
    OURS_COVERAGE_FORWARD = "ours_coverage_forward"
    NOMINAL_DRIVE = "nominal_drive"


_DRIVE = "loop: {capture_while_driving: true}"
_FORWARD = "loop: {capture_forward: true}"
_COVERAGE = "nbv: {objective: fisher_coverage}"
# Scenario overrides (YAML) of the variants that change settings.
VARIANT_OVERRIDES = {
    Variant.PLAIN_ASTAR: "{planning: {proxy_radius: 0.0}}",
    Variant.OURS_DRIVE: f"{{{_DRIVE}}}", Variant.NOMINAL_DRIVE: f"{{{_DRIVE}}}",
    Variant.OURS_FORWARD: f"{{{_FORWARD}}}",
    Variant.OURS_COVERAGE: f"{{{_COVERAGE}}}",
    Variant.OURS_COVERAGE_DRIVE: f"{{{_COVERAGE}, {_DRIVE}}}",
    Variant.OURS_COVERAGE_FORWARD: f"{{{_COVERAGE}, {_FORWARD}}}",
}
# Each NBV variant's baseline: nominal heading with the same captures (nominal's forward view
# is its NBV view, so the forward policy's baseline is plain nominal).
BASELINE = {
    Variant.OURS: Variant.NOMINAL, Variant.OURS_FORWARD: Variant.NOMINAL,
    Variant.OURS_COVERAGE: Variant.NOMINAL, Variant.OURS_COVERAGE_FORWARD: Variant.NOMINAL,
    Variant.OURS_DRIVE: Variant.NOMINAL_DRIVE, Variant.OURS_COVERAGE_DRIVE: Variant.NOMINAL_DRIVE,
}


def baseline_pairs(names) -> list[tuple[Variant, Variant]]:
    """(NBV variant, its baseline) for each `BASELINE` pair whose two variants are among
    `names` (variant names), in `BASELINE`'s order."""
    present = set(names)
    return [(v, b) for v, b in BASELINE.items() if v.value in present and b.value in present]


# The variants that differ from "ours" only in the view rule (re-scored on the final map).
PLAIN_VIEW_RULE_VARIANTS = (Variant.OURS, Variant.NOMINAL, Variant.RANDOM, Variant.SWEEP36,
                            Variant.GLOBAL_FISHERRF)
SWEEP_BINS = 36  # yaw bins of the sweep and of global FisherRF
RANDOM_SEED_STRIDE = 100003  # random-yaw seeds: job seed × stride + decision index


def as_variant(name: str) -> Variant:
    try:
        return Variant(name)
    except ValueError:
        raise ConfigError(f"variant {name!r} is unknown; use one of {[v.value for v in Variant]}") from None


def _random_select(seed: int):
    """nbv.random_view with a fresh seed per decision (job seed × stride + decision index)."""
    counter = itertools.count()

    def select(*args, **kw):
        return nbv_mod.random_view(*args, seed=int(seed) * RANDOM_SEED_STRIDE + next(counter), **kw)

    return select


def view_rule(variant: Variant, seed: int):
    """The NBV rule of `variant` (signature of nbv.select_view); the random rule draws a new
    seed per call, in call order, from the job seed."""
    rules = {
        **{v: nbv_mod.select_view for v in (Variant.OURS, Variant.PLAIN_ASTAR, *BASELINE)},
        Variant.NOMINAL: nbv_mod.nominal_view, Variant.NOMINAL_DRIVE: nbv_mod.nominal_view,
        Variant.SWEEP36: functools.partial(nbv_mod.sweep_view, n_bins=SWEEP_BINS),
        Variant.GLOBAL_FISHERRF: functools.partial(nbv_mod.global_fisherrf_view, n_bins=SWEEP_BINS),
    }
    return _random_select(seed) if variant is Variant.RANDOM else rules[variant]


def variant_cores(cores: LoopCores, scenario, variant: Variant, seed: int, *, camera, X_BC,
                  grid2) -> LoopCores:
    """`cores` with the NBV core of `variant` (None stays None: NBV off)."""
    if cores.nbv is None:
        return cores
    nbv = functools.partial(choose_view, scenario=scenario, camera=camera, X_BC=X_BC, grid2=grid2,
                            select=view_rule(variant, seed))
    return dataclasses.replace(cores, nbv=nbv)
