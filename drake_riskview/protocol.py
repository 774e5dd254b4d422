"""The loop's protocol: the values that travel on the abstract ports and live in the abstract
states of the loop's systems, and the Enums of modes, supervisor phases and plan kinds. No Drake
imports: the pure step functions (supervisor.py, base_motion.py) and the tests use these values
without pydrake. docs/interfaces.md ("Loop protocol") lists each request / count pair, who
writes it and who reads it.

Drake deep-copies abstract state twice per unrestricted update and stores output values by
reference. The map (thousands of splats, a Fisher prior, an observed-space grid) is far too big
to copy ten times a second, so it lives in a `MapHandle` whose ``__deepcopy__`` returns itself.

ALIASING: every copy of a context (``context.Clone()``, a second Simulator on the same context
model, Drake's scratch states) shares the same `MapHandle` object. The loop's systems never
rely on copies being independent: the mapper creates a fresh handle in its first update (so
two contexts allocated from one system start with distinct maps), and readers compare the
handle's monotonic ``version`` / ``capture_count`` counters instead of object identity. Do not
mutate a handle outside the mapper's update event.

The other values (risk snapshot, plans, NBV yaws, controller progress) are small and immutable
once built: a new object replaces the old one, so copies are cheap and safe.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class BaseMode(str, enum.Enum):
    """What the base is doing (base_motion.base_motion_step)."""

    IDLE = "idle"  # the last plan is done (or none came yet): waiting for a new plan
    DRIVE = "drive"  # driving in a straight line to local waypoint k
    WAIT_NBV = "wait_nbv"  # at waypoint k, waiting for its view yaw (Progress.nbv_request)
    TURN = "turn"  # turning in place to the target yaw
    WAIT_CAPTURE = "wait_capture"  # waiting until the map holds every requested capture


class SupervisorPhase(str, enum.Enum):
    """The supervisor's run state (supervisor.supervisor_step); all but RUNNING are terminal."""

    RUNNING = "running"
    GOAL_REACHED = "goal_reached"
    UNREACHABLE = "unreachable"
    FAILED = "failed"


class PlanKind(str, enum.Enum):
    """A planner command: follow a local path, or turn in place through a list of yaws."""

    PATH = "path"
    LOOK = "look"
    NONE = "none"  # the marker for "no plan yet on this segment" inside the supervisor


SEED_REASON = "seed"  # the reason of the look-around that seeds the map at the start


class CaptureKind(str, enum.Enum):
    """Why the base asked for a keyframe (base_motion.base_motion_step)."""

    SEED = "seed"  # a yaw of the seed look-around at the start
    LOOK = "look"  # a yaw of an exploration look-around
    WAYPOINT = "waypoint"  # the view at a local waypoint, at the yaw the NBV selector chose
    FORWARD = "forward"  # the forward view after it (loop.capture_forward)
    DRIVE = "drive"  # while driving between waypoints (loop.capture_while_driving)


@dataclass
class StageTimer:
    """Wall-clock seconds, call counts and the slowest call per stage (mapping, risk, planning,
    nbv...): the mean says what a stage costs, the maximum what a real-time budget must allow."""

    seconds: dict = field(default_factory=dict)
    calls: dict = field(default_factory=dict)
    slowest: dict = field(default_factory=dict)

    def add(self, stage: str, seconds: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + float(seconds)
        self.calls[stage] = self.calls.get(stage, 0) + 1
        self.slowest[stage] = max(self.slowest.get(stage, 0.0), float(seconds))

    def as_dict(self) -> dict:
        return {
            k: {"total_s": round(v, 4), "calls": self.calls[k],
                "mean_s": round(v / max(1, self.calls[k]), 4), "max_s": round(self.slowest[k], 4)}
            for k, v in sorted(self.seconds.items())
        }

    def __deepcopy__(self, memo):
        return self


class MapHandle:
    """The live map: the mapping core (splats + Fisher prior), the observed-space grid and
    counters. Shared by reference (see the module docstring).

    Attributes:
      core: the mapping object (``.add_keyframe(rgb, depth, X_WC)``, ``.map``; optionally
        ``.prior_for(rows)``, a Fisher prior computed when read), or None for the placeholder
        that a freshly allocated context holds until the mapper's first update.
      observed: the observed-space object (``.integrate(depth, camera, X_WC)``) or None.
      version: increments whenever the map changes (each keyframe).
      capture_count: number of capture requests the map has incorporated.
      keyframes: list of per-keyframe records for reports (`cores.add_capture`: time s, the
        capture number, X_WC [4, 4] the pose it was mapped at, stats).
    """

    def __init__(self, core: Any = None, observed: Any = None):
        self.core = core
        self.observed = observed
        self.version = 0
        self.capture_count = 0
        self.keyframes: list[dict] = []
        self.timer = StageTimer()

    @property
    def is_placeholder(self) -> bool:
        return self.core is None

    @property
    def gmap(self):
        """The `GaussianMap` (or None for the placeholder)."""
        return None if self.core is None else self.core.map

    def __deepcopy__(self, memo):
        return self

    def __repr__(self):
        return f"MapHandle(version={self.version}, captures={self.capture_count})"


@dataclass(frozen=True)
class RiskRegion:
    """The x-y box (metres, world frame) where the planner needs α next: the local region of the
    segment it pursues plus a margin (`supervisor.risk_region`). lower, upper: [2] metres."""

    lower: tuple[float, float]
    upper: tuple[float, float]

    def covers(self, other: RiskRegion | None) -> bool:
        """This box contains `other` (None, the whole grid, is covered by nothing but None)."""
        return other is not None and all(
            a <= b and c >= d for a, b, c, d in zip(self.lower, other.lower, self.upper, other.upper))

    def __deepcopy__(self, memo):
        return self  # immutable


@dataclass(frozen=True)
class RiskSnapshot:
    """The risk field and safe grid computed from one map version, over one region.

    grid: the 2-D planning `GridSpec` of the region (ground mode): a sub-grid of the loop's
      planning grid (the whole grid when `region` is None).
    alpha: [grid.shape] metres, AV@R risk field (low = risky; capped at `risk.alpha_cap`;
      -inf where never evaluated).
    safe: [grid.shape] bool, alpha >= threshold and (if unknown is unsafe) observed free.
    threshold: metres, the α a cell needs to be safe (`config.safe_threshold`); every rule
      that compares α with γ on this snapshot (exploration's unknown cells) reads it here.
    observed_free: [grid.shape] bool, cells that depth rays have observed as free (or None).
    map_version / capture_count: the map state this was computed from.
    field: point queries `.at(points [M, 2]) -> [M]` over `grid` (a `risk_local.BoxField` or a
      `risk_field.RiskField`), or None.
    region: the `RiskRegion` this snapshot was asked for (None: the whole grid).
    local: the risk system's incremental store (`risk_local.LocalRiskField`) that the next
      update continues from. ALIASING: it is shared by every snapshot of a run and mutated by
      the next update; only the risk core reads it (the others read alpha / field).
    evaluated: vertices the update evaluated (bounded by the region, not the scene).
    """

    grid: Any
    alpha: np.ndarray
    safe: np.ndarray
    threshold: float
    observed_free: np.ndarray | None
    map_version: int
    capture_count: int
    field: Any = None
    region: RiskRegion | None = None
    local: Any = None
    evaluated: int = 0

    def __deepcopy__(self, memo):
        return self  # immutable


@dataclass(frozen=True)
class PlanSnapshot:
    """One command from the planner to the controller.

    kind: PlanKind.PATH (follow `path` then stop) or PlanKind.LOOK (turn in place through
      `yaws`, capturing at each one; used to seed the map and to explore when no proxy subgoal
      exists).
    path: [K, 2] metres, local waypoints r^1..r^K in W (the first is near the current pose).
    yaws: [L] radians for "look" plans.
    subgoal: [2] metres, the goal of this plan (a proxy when `is_proxy`).
    segment: index j of the reference waypoint this plan heads to.
    mask_centers / mask_radii: the forward mask Π_Z balls ([K, 2|3] metres, [K] metres).
    """

    plan_id: int
    kind: PlanKind
    path: np.ndarray
    yaws: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    subgoal: np.ndarray | None = None
    is_proxy: bool = False
    segment: int = 0
    reason: str = ""
    mask: Any = None
    mask_centers: np.ndarray | None = None
    mask_radii: np.ndarray | None = None
    # An exploration move to the edge of the known safe space: reaching its end is NOT reaching
    # (a proxy of) the reference waypoint.
    explore: bool = False

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class NbvYaws:
    """Yaws chosen so far for the local waypoints of plan `plan_id`: [K] radians, NaN where not
    yet chosen; `eig` / `nominal_eig` [K] the objective at the chosen and the nominal yaw.
    `history` keeps one `NbvRecord` per view chosen over the whole run (all plans), for the
    report's EIG-per-waypoint figure and % gain."""

    plan_id: int
    yaws: np.ndarray
    eig: np.ndarray
    nominal_eig: np.ndarray
    history: tuple = ()

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class NbvRecord:
    """One NBV decision: plan and waypoint index, time (s), position p_WB [2] metres, the chosen
    and the nominal yaw (radians), their EIG, and the wall-clock seconds it took."""

    plan_id: int
    k: int
    time: float
    p_WB: tuple
    yaw: float
    nominal_yaw: float
    eig: float
    nominal_eig: float
    seconds: float


@dataclass(frozen=True)
class CaptureRecord:
    """One capture request of the base: its number (the `captures_requested` count it raised,
    the mapper's `MapHandle.capture_count` once mapped), its `CaptureKind`, the plan it served
    and the index k of its local waypoint or look yaw in it, and the yaw (radians, the base's
    estimate) the base turned to for it (NaN while driving)."""

    capture: int
    kind: CaptureKind
    plan: PlanSnapshot
    k: int
    target_yaw: float

    def __deepcopy__(self, memo):
        return self  # immutable


@dataclass(frozen=True)
class Progress:
    """What the controller reports: the plan it executes, where it is in it, and its requests.

    mode: the `BaseMode`.
    done_plan_id: the last plan fully executed (0 = none).
    nbv_request: (plan_id, waypoint index k, captures_requested) or None.
    captures_requested: total capture requests so far (the mapper answers each one).
    """

    plan_id: int = 0
    done_plan_id: int = 0
    waypoint: int = 0
    mode: BaseMode = BaseMode.IDLE
    nbv_request: tuple | None = None
    captures_requested: int = 0

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class PlannerStatus:
    """The supervisor's state as seen from outside: `state` is a `SupervisorPhase`; `segment` is
    the index of the reference waypoint being pursued."""

    state: SupervisorPhase = SupervisorPhase.RUNNING
    segment: int = 1
    reason: str = ""
    plans: int = 0
    proxies: int = 0
    explorations: int = 0

    @property
    def terminal(self) -> bool:
        return self.state != SupervisorPhase.RUNNING

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class LocalPlanResult:
    """What the planning core returns for one segment (cores.py, over planning.LocalPlan).

    ok: a path exists; path [K, 2] metres (first point at the start); subgoal [2] metres;
    is_proxy: the subgoal replaces an unsafe goal; reason: why planning failed (when not ok).
    mask: the `planning.ForwardMask` (or None); mask_centers [K, 2|3], mask_radii [K] metres.
    """

    ok: bool
    path: np.ndarray | None = None
    subgoal: np.ndarray | None = None
    is_proxy: bool = False
    reason: str = ""
    mask: Any = None
    mask_centers: np.ndarray | None = None
    mask_radii: np.ndarray | None = None


# ------------------------------------------------------------------------------------------------
# The handshake rules (docs/interfaces.md, "Loop protocol"), for the systems and the tests
# ------------------------------------------------------------------------------------------------
def capture_due(requested: int, handle: MapHandle) -> bool:
    """The mapper adds a keyframe when the base's capture counter is ahead of the map's."""
    return requested > handle.capture_count


def risk_update_due(handle: MapHandle, snap: RiskSnapshot | None, progress: Progress | None,
                    region: RiskRegion | None = None) -> bool:
    """The risk field is recomputed for a new map version or a region the snapshot does not
    cover (`risk_covers`), and, when the base's progress is known, only while the base is IDLE
    (the planner needs it then, not after every keyframe of a look-around; it waits until the
    field includes every capture anyway)."""
    if handle.is_placeholder or handle.version == 0:
        return False
    if snap is not None and snap.map_version == handle.version and risk_covers(snap, region):
        return False
    return progress is None or progress.mode == BaseMode.IDLE


def risk_covers(snap: RiskSnapshot | None, region: RiskRegion | None) -> bool:
    """The snapshot holds α over `region` (None: the whole grid, covered only by a whole-grid
    snapshot). The planner plans only on a snapshot that covers the region it needs."""
    if snap is None:
        return False
    return snap.region is None or snap.region.covers(region)


def nbv_request_due(progress: Progress, plan: PlanSnapshot | None, map_captures: int,
                    chosen: NbvYaws | None) -> int | None:
    """The local waypoint k whose view yaw the NBV selector should choose now, or None: the
    base asks (``progress.nbv_request``) for the current PATH plan, the map holds every capture
    asked for before, and k has no yaw yet."""
    if progress.nbv_request is None:
        return None
    plan_id, k, captures = progress.nbv_request
    if plan is None or plan.plan_id != plan_id or plan.kind != PlanKind.PATH:
        return None
    if map_captures < captures:
        return None
    if chosen is not None and chosen.plan_id == plan_id and np.isfinite(chosen.yaws[k]):
        return None
    return int(k)


def with_nbv_choice(chosen: NbvYaws | None, plan: PlanSnapshot, rec: NbvRecord) -> NbvYaws:
    """`chosen` with the decision `rec` (for waypoint rec.k of `plan`) filled in; a new plan
    starts from all-NaN yaws. The history keeps every decision of the run."""
    if chosen is None or chosen.plan_id != plan.plan_id:
        nan = np.full(len(plan.path), np.nan)
        chosen = NbvYaws(plan.plan_id, nan, nan.copy(), nan.copy(),
                         () if chosen is None else chosen.history)
    yaws, eigs, noms = chosen.yaws.copy(), chosen.eig.copy(), chosen.nominal_eig.copy()
    yaws[rec.k], eigs[rec.k], noms[rec.k] = rec.yaw, rec.eig, rec.nominal_eig
    return NbvYaws(plan.plan_id, yaws, eigs, noms, chosen.history + (rec,))

