"""One grasp scenario on the emulated reference rig, the same for every controller `handctl compare` runs.

A *case* is one object and what happens to it: its mass m and friction mu (the emulator's
world is built with them), the acceleration a of the ball-screw table that drops away under
it, and a disturbance during the hold (a downward force pulse, or an added weight).
`sample_cases(count, seed)` draws them from one seeded generator, case after case, so the
first k cases of any run with the same seed are the same objects.

The timeline (`Timeline`, simulated time; t = 0 when the table starts down):

    approach     the contender closes the fingers its own way (as in its paper's experiment)
    -settle_s    the object stands on the table, squeezed; a controller that its experiment
                 starts with the table (FLC2) waits with the gripper standing still
    0            the table moves down table_distance_m at a: the load passes to the fingers
    disturbance_at_s
                 pulse: an extra downward force for pulse_s; added weight: the same force
                 from here to the end (the weight of an added mass, without its inertia)
    end_s        the run ends

Both disturbances are a force on the object's free joint (MuJoCo qfrc_applied along world
z), set between SYNC steps, so they act from the next control period on.

What is recorded every SYNC (2 ms), from the emulator's world, so every contender is measured
the same way whatever it senses: the grasp force (mean of both pads' contact normal forces),
the object's slip down the fingertips (mean of both pads, from t = 0), its speed; and, for the
figure, what the drivers report (mean F/T Fz) and the force the controller asks for.
Each step waits for both F/T boards' sample of that SYNC (`SampledRig`) before a controller
reads them, so a run gives the same numbers however loaded the machine is (tested for
eq12-pi and flc); the tactile images (38.8 Hz, 15 frames each) are taken as they arrive.

The metrics of one case (`case_metrics`):

- ``min_force_N``: the least grasp force per finger that holds the object once it hangs in
  the fingers, (m g + W) / (2 mu), W the added weight (0 for a pulse: the pulse is
  transient). The fingers stand still while the table drops away, so the object does not
  accelerate and the load is its weight: the lifting hand's m (g + a) becomes m g here; a
  sets how fast the load passes to the fingers.
- ``peak_force_N`` / ``peak_over_min``: the largest grasp force from t = 0 to the end, over
  ``min_force_N``.
- ``hold_over_min``: the mean grasp force over the last 0.2 s over ``min_force_N`` (the fifth
  paper: humans hold at 1.1-1.4); None when dropped.
- ``slip_mm``: the largest slip down the fingertips from t = 0 (it includes the pads'
  elastic shear under the load, m g / (2 k_t), 0.05 mm for 0.2 kg).
- ``disturbance_slip_mm``: the slip the disturbance added (end minus just before it).
- ``dropped``: at the end the fingers do not carry the object: it stands on the table
  again (fell the table's travel), has slid out from between the pads, or is still sliding
  (faster than ``AT_REST_M_S``). An object that slid a few mm and was caught is held, and
  its slip says how far it went.
- ``reaction_s``: slip onset to force increase. Onset: the first time the slip exceeds the
  pads' elastic shear under the whole load by ``SLIP_ONSET_MARGIN_M`` (the contact slides).
  Increase: the first time, from the start of the phase the onset fell in (t = 0, or the
  disturbance), the grasp force stands ``FORCE_RISE_N`` above its mean over the 50 ms before
  that start. Negative when the force rose before the object slid (a law that squeezes on
  the load change, or on its own); None when the object never slid or the force never rose.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Awaitable, Callable

import numpy as np

from handbus.controllers.runtime import StepTicker
from handbus.experiments.base import ExperimentError

GRAVITY = 9.81
DISTURBANCES = ("pulse", "added_weight")

#: The ranges objects are drawn from (uniform). The smallest mass keeps the emulator's pad
#: shear stiffness at its 2e4 N/m (it is lowered below ~0.11 kg); the largest minimum force,
#: 0.4 kg at mu 0.33 plus an added half weight, is 8.9 N per finger: eq. 12 then asks for
#: 9.9 N, within the first paper's 10 N steady limit (half the rated 20 N); the median
#: object needs about 2.5 N, and a good share more than the third and fifth papers' 4 N.
MASS_RANGE_KG = (0.12, 0.4)
FRICTION_RANGE = (0.33, 0.8)
#: The first paper's two table accelerations bound the range.
ACCELERATION_RANGE_M_S2 = (0.3, 2.0)
#: Pulse height and added weight, as a share of the object's weight.
PULSE_RANGE = (0.3, 1.0)
ADDED_WEIGHT_RANGE = (0.2, 0.5)

#: Dropped: still sliding this fast at the end (m/s), or back on the table: its bottom less
#: than this above the table top (m).
AT_REST_M_S = 1e-3
ON_TABLE_M = 1e-3
#: Slip onset: this much beyond the pads' elastic shear under the whole load (m).
SLIP_ONSET_MARGIN_M = 5e-5
#: Force increase: this far above the level before (N; ~20x the F/T noise of the mean Fz).
FORCE_RISE_N = 0.1
#: The level before a phase: the mean over this long before it starts (s).
BEFORE_WINDOW_S = 0.05
#: The holding force: the mean over the last this long (s).
HOLD_WINDOW_S = 0.2


@dataclass(frozen=True)
class GraspCase:
    """One object and what happens to it (SI units)."""

    index: int
    mass_kg: float
    friction: float
    table_acceleration_m_s2: float
    disturbance: str                # "pulse" or "added_weight"
    disturbance_N: float            # the extra downward force on the object

    @property
    def sustained_load_N(self) -> float:
        """What the fingers must carry once it hangs, the added weight included."""
        return self.mass_kg * GRAVITY + (self.disturbance_N if self.disturbance == "added_weight" else 0.0)

    @property
    def min_force_N(self) -> float:
        return self.sustained_load_N / (2.0 * self.friction)

    def as_dict(self) -> dict:
        return {**asdict(self), "min_force_N": self.min_force_N}


def sample_cases(count: int, seed: int) -> list[GraspCase]:
    """``count`` cases from ``numpy.random.default_rng(seed)``, each drawn in the same order
    (mass, mu, a, kind, size), so a shorter run is the start of a longer one."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"the number of objects must be a whole number >= 1, got {count!r}")
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(count):
        mass = float(rng.uniform(*MASS_RANGE_KG))
        mu = float(rng.uniform(*FRICTION_RANGE))
        accel = float(rng.uniform(*ACCELERATION_RANGE_M_S2))
        kind = DISTURBANCES[int(rng.integers(len(DISTURBANCES)))]
        share = float(rng.uniform(*(PULSE_RANGE if kind == "pulse" else ADDED_WEIGHT_RANGE)))
        cases.append(GraspCase(i, round(mass, 4), round(mu, 3), round(accel, 3), kind,
                               round(share * mass * GRAVITY, 4)))
    return cases


@dataclass(frozen=True)
class Timeline:
    """The scenario's times (s) and the table travel (m), the same for every contender."""

    settle_s: float = 0.4
    table_distance_m: float = 0.03
    disturbance_at_s: float = 1.0
    pulse_s: float = 0.1
    end_s: float = 2.0

    def __post_init__(self):
        # the slowest move (0.3 m/s^2 over the distance) must be over before the disturbance
        slowest = math.sqrt(2.0 * self.table_distance_m / ACCELERATION_RANGE_M_S2[0])
        if not (self.settle_s > BEFORE_WINDOW_S and self.disturbance_at_s > slowest + BEFORE_WINDOW_S
                and self.end_s >= self.disturbance_at_s + self.pulse_s + HOLD_WINDOW_S):
            raise ValueError(f"timeline {self}: need settle_s > {BEFORE_WINDOW_S} s, disturbance_at_s after "
                             f"the slowest table move ({slowest:.2f} s) and end_s after the pulse plus "
                             f"{HOLD_WINDOW_S} s")

    def disturbance_force(self, case: GraspCase, t: float) -> float:
        """The extra downward force on the object at time t (N)."""
        if t < self.disturbance_at_s:
            return 0.0
        if case.disturbance == "pulse" and t >= self.disturbance_at_s + self.pulse_s:
            return 0.0
        return case.disturbance_N


# -- what a contender provides ------------------------------------------------------------
@dataclass
class Engagement:
    """A contender with its fingers on the object: the loop it runs in, its controller
    (active already, or from the table start), and what it asks for (N per finger, NaN when
    it commands no force)."""

    loop: Any                                   # handbus.controllers.runtime.ControlLoop
    controller: Any                             # handbus.controllers.runtime.Controller
    start_with_table: bool = False
    reference: Callable[[], float] = lambda: math.nan


@dataclass(frozen=True)
class Contender:
    """One paper's grasp controller wired to the reference gripper. ``engage(arena,
    make_ticker)`` (an Arena) closes the fingers as its experiment does and returns the
    Engagement; its loop must tick with ``make_ticker(period_s)`` (the scenario records
    every SYNC)."""

    name: str
    paper: str
    summary: str
    parameters: dict
    engage: Callable[[Any, Callable[[float], StepTicker]], Awaitable[Engagement]]


# -- the run -------------------------------------------------------------------------------
#: Longest wait (wall time) for an F/T board's sample of a SYNC after the drives answered it.
SAMPLE_WAIT_S = 1.0
FT_BOARDS = ("ft_left", "ft_right")


class SampledRig:
    """The host Rig, with ``step()`` returning only once every F/T board has delivered its
    sample of that SYNC. Rig.step returns when the drives have answered the SYNC; the F/T
    frames of the same SYNC may still be on their way, and a controller that read the board
    then would see the previous sample in one run and this one in another (eq. 12's df is
    sensitive to that). Waiting for them makes a run the same whatever the machine's load.
    Everything else falls through to the Rig."""

    def __init__(self, rig, boards: tuple[str, ...] = FT_BOARDS):
        self._rig = rig
        self._boards = [rig.ft(name) for name in boards]

    def __getattr__(self, name: str):
        return getattr(self._rig, name)

    async def step(self) -> None:
        before = [board.counters.samples for board in self._boards]
        await self._rig.step()
        waited = 0.0
        while any(board.counters.samples == n for board, n in zip(self._boards, before)):
            if waited > SAMPLE_WAIT_S:
                late = [b.name for b, n in zip(self._boards, before) if b.counters.samples == n]
                raise ExperimentError(f"no F/T sample from {', '.join(late)} within {SAMPLE_WAIT_S:g} s of a SYNC")
            await asyncio.sleep(1e-4)
            waited += 1e-4


@dataclass
class Arena:
    """What a contender gets: the rig (stepping with the sensors' samples in), the emulator's
    world (geometry and constants; ground truth is the scenario's), the rig's bus budget."""

    rig: Any
    world: Any
    bus_budget: Callable[[], Any]


@dataclass
class CaseTrace:
    """One contender on one case, one sample per SYNC from the settle on (t = 0: table starts)."""

    contender: str
    case: GraspCase
    t: list[float] = field(default_factory=list)
    force: list[float] = field(default_factory=list)         # N per finger, world (both pads' mean)
    sensed_force: list[float] = field(default_factory=list)  # N, mean F/T Fz (what drivers see)
    reference: list[float] = field(default_factory=list)     # N, what the controller asks for
    slip: list[float] = field(default_factory=list)          # m down the fingertips, world
    speed: list[float] = field(default_factory=list)         # m/s, object, world
    pad_shear_stiffness: float = math.nan                    # N/m per pad (the world's bristle)
    end_on_table: bool = False                               # the object's bottom on the table top
    end_between_pads: bool = True                            # the pads' centres within its height
    simulated_s: float = 0.0

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), dtype=float)


class _SyncRecorder:
    """Steps the rig one SYNC at a time for the loop's ticker, and after each SYNC applies
    the disturbance and records the world (once `start` is called)."""

    def __init__(self, emu: Arena, case: GraspCase, timeline: Timeline, trace: CaseTrace, engagement_ref: list):
        self.emu, self.case, self.timeline, self.trace = emu, case, timeline, trace
        self.engagement = engagement_ref
        self.t0: float | None = None
        self.marked = False
        model = emu.world.model
        self.object_dof_z = int(model.jnt_dofadr[model.joint("object").id]) + 2

    def ticker(self, period_s: float) -> StepTicker:
        syncs = round(period_s / self.emu.rig.period_s)
        if syncs < 1 or abs(syncs * self.emu.rig.period_s - period_s) > 1e-9:
            raise ExperimentError(f"control period {period_s * 1e3:g} ms is not a whole number of the rig's "
                                  f"{self.emu.rig.period_s * 1e3:g} ms SYNC periods")

        async def step() -> None:
            for _ in range(syncs):
                await self.emu.rig.step()
                self._after_sync()

        return StepTicker(step, syncs * self.emu.rig.period_s)

    def start(self, t0: float) -> None:
        self.t0 = t0

    def time(self) -> float:
        return self.emu.world.time - (self.t0 if self.t0 is not None else math.nan)

    def _after_sync(self) -> None:
        if self.t0 is None:
            return
        world, trace = self.emu.world, self.trace
        t = world.time - self.t0
        if t >= -1e-9 and not self.marked:
            world.mark_slip_reference()     # slip counts from the table start
            self.marked = True
        with world.lock:
            world.data.qfrc_applied[self.object_dof_z] = -self.timeline.disturbance_force(self.case, t)
        rig = self.emu.rig
        left, right = rig.ft("ft_left").latest_valid, rig.ft("ft_right").latest_valid
        trace.t.append(t)
        trace.force.append(0.5 * (world.contact_normal_force("left") + world.contact_normal_force("right")))
        trace.sensed_force.append(0.5 * (float(left.wrench[2]) + float(right.wrench[2]))
                                  if left is not None and right is not None else math.nan)
        engagement = self.engagement[0]
        trace.reference.append(float(engagement.reference()) if engagement is not None else math.nan)
        slip = -0.5 * float(world.object_slip("left")[1] + world.object_slip("right")[1]) if self.marked else 0.0
        trace.slip.append(slip)
        trace.speed.append(float(np.linalg.norm(world.object_velocity())))


async def run_case(open_rig, contender: Contender, case: GraspCase, timeline: Timeline = Timeline(), *,
                   progress: Callable[[str, float], None] = lambda phase, fraction: None) -> CaseTrace:
    """``contender`` on ``case``: a fresh emulated rig with the case's object, the timeline,
    the trace. ``open_rig`` is runner.open_rig (or one like it: object_mass=, object_friction=)."""
    trace = CaseTrace(contender.name, case)
    emu = await open_rig(object_mass=case.mass_kg, object_friction=case.friction)
    async with emu:
        world = emu.world
        trace.pad_shear_stiffness = float(world.pad_friction_gains.k_t)
        progress("homing, taring", 0.0)
        await emu.prepare()
        engaged: list[Engagement | None] = [None]
        arena = Arena(SampledRig(emu.rig), world, emu.bus_budget)
        recorder = _SyncRecorder(arena, case, timeline, trace, engaged)
        progress("closing", 0.1)
        engagement = await contender.engage(arena, recorder.ticker)
        engaged[0] = engagement
        loop, controller = engagement.loop, engagement.controller
        name = getattr(controller, "name", contender.name)
        recorder.start(world.time + timeline.settle_s)
        start = world.time

        async def cycle() -> None:
            await loop.cycle()
            if not engagement.start_with_table or recorder.time() > 0:
                if name not in loop.active:
                    detail = loop.events[-1].detail if loop.events else "no event"
                    raise ExperimentError(f"{contender.name} on object {case.index}: the controller was stopped: "
                                          f"{detail}")

        def report(phase: str) -> None:
            total = timeline.settle_s + timeline.end_s
            progress(phase, 0.1 + 0.9 * min(1.0, (world.time - start) / total))

        try:
            while recorder.time() < -1e-9:
                await cycle()
                report("on the table")
            if engagement.start_with_table:
                loop.activate(controller)
            move = asyncio.create_task(emu.rig.table().move_down(case.table_acceleration_m_s2,
                                                                 timeline.table_distance_m))
            try:
                cycles = 0
                while recorder.time() < timeline.end_s - 1e-9:
                    await cycle()
                    cycles += 1
                    if move.done() and move.exception() is not None:
                        await move       # the table failed: say so
                    if cycles % 25 == 0:
                        report("table down" if recorder.time() < timeline.disturbance_at_s else case.disturbance)
                await move
            finally:
                if not move.done():
                    move.cancel()
        finally:
            with world.lock:
                world.data.qfrc_applied[recorder.object_dof_z] = 0.0
            loop.close()
        half_height = float(world.model.geom("object").size[2])
        bottom = float(world.object_position()[2]) - half_height
        trace.end_on_table = bottom - world.table_position() < ON_TABLE_M
        pad_z = 0.5 * float(world.fingertip_position("left")[2] + world.fingertip_position("right")[2])
        trace.end_between_pads = abs(float(world.object_position()[2]) - pad_z) < half_height
        trace.simulated_s = world.time
    return trace


# -- the metrics ---------------------------------------------------------------------------
def _first(t: np.ndarray, mask: np.ndarray) -> float:
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else math.nan


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def case_metrics(trace: CaseTrace, timeline: Timeline = Timeline()) -> dict:
    """The metrics of the module docstring for one trace (None where not defined)."""
    case = trace.case
    t, force, slip, speed = (trace.array(n) for n in ("t", "force", "slip", "speed"))
    after = t >= 0.0
    f_min = case.min_force_N
    peak = float(np.max(force[after]))
    end_slip = float(slip[-1])
    max_slip = float(np.max(slip[after]))
    end_speed = float(np.mean(speed[t >= t[-1] - 0.01]))
    dropped = trace.end_on_table or not trace.end_between_pads or end_speed >= AT_REST_M_S
    tail = t >= t[-1] - HOLD_WINDOW_S
    hold = float(np.mean(force[tail]))
    # the pads' elastic shear under the whole load: the slip of a contact that still sticks
    shear = 0.5 * case.sustained_load_N / trace.pad_shear_stiffness
    onset = _first(t, after & (slip > shear + SLIP_ONSET_MARGIN_M))
    phase_start = 0.0 if not (onset >= timeline.disturbance_at_s) else timeline.disturbance_at_s
    before = (t >= phase_start - BEFORE_WINDOW_S) & (t < phase_start)
    level = float(np.mean(force[before]))
    rise = _first(t, (t >= phase_start) & (force > level + FORCE_RISE_N)) if math.isfinite(onset) else math.nan
    d_at = timeline.disturbance_at_s
    before_disturbance = float(slip[np.flatnonzero(t < d_at)[-1]])
    return {
        "dropped": bool(dropped),
        "min_force_N": round(f_min, 4),
        "peak_force_N": round(peak, 4),
        "peak_over_min": round(peak / f_min, 4),
        "hold_force_N": round(hold, 4),
        "hold_over_min": None if dropped else round(hold / f_min, 4),
        "slip_mm": round(1e3 * max_slip, 4),
        "end_slip_mm": round(1e3 * end_slip, 4),
        "disturbance_slip_mm": round(1e3 * (end_slip - before_disturbance), 4),
        "end_speed_mm_s": round(1e3 * end_speed, 4),
        "slip_onset_s": _finite_or_none(round(onset, 4)),
        "force_rise_s": _finite_or_none(round(rise, 4)),
        "reaction_s": _finite_or_none(round(rise - onset, 4)),
        "onset_phase": None if not math.isfinite(onset) else ("disturbance" if phase_start > 0 else "table"),
    }
