"""tactile-adaptive-grasp: the third paper's adaptive grasp-force experiment (Sec. IV-C, Figs. 13-15) on the emulated three-finger rig.

Cylinders (Figs. 13-14): the 52 g paper-wrapped cylinder plus 0, 100, 200 and 300 g. The
three fingers touch it with a thumb force of 0.3 N (the others half of it each, the
equilibrium of forces), at 0.6 s the hand starts lifting it 40 mm in 5 s and holds it there
until 16 s. The desired thumb force F_CNTy^cmd follows eqs. 14-20 (Table II) from the slip
the tactile pads feel (eqs. 13, 15): it rises while the weight comes onto the fingers and
settles where the slip stops. Checked: nothing is dropped, the steady F_cmd grows in
proportion to the mass (the linear fit and its R^2 are reported).

Slippery cube (Fig. 15): a cube dusted with powder (low friction), touched with 1.0 N and
lifted 40 mm in 5 s from 0.6 s. The slip-driven update of eqs. 21-22 (the paper's early
method, C_Sc = 0.20, G_S = 0, C_o = 0.017) raises the force and holds it; the constant
1.0 N comparison drops it.

The paper gives neither the cylinder's nor the cube's friction, nor the cube's mass: the
defaults (mu 0.8 for paper on the viscoelastic pad, a 100 g cube at mu 0.2) are assumptions, overridable.
The emulator's world gives the ground truth (object height against the hand's, the pads'
contact forces) for held or dropped.
"""

from __future__ import annotations

from pathlib import Path

from handbus.experiments.base import Experiment, ExperimentContext, ExperimentError, ExperimentResult, Param
from handbus.experiments import tactile_adaptive_report as report
from handbus.experiments.tactile_adaptive_control import ADAPTIVE, CONSTANT, EQ21
from handbus.rig_catalog import packaged_rig

NAME = "tactile-adaptive-grasp"
GRAVITY = 9.81
#: The paper's added weights (kg) on the 52 g cylinder.
PAPER_ADDED_MASSES = (0.0, 0.1, 0.2, 0.3)
#: Table I: the thumb's maximum fingertip force (N); F_cmd is capped there.
THUMB_MAX_FORCE_N = 4.0
#: Thumb, index, middle: the fingers at +-35 deg opposite the thumb press with
#: 1/(2 cos 35 deg) of its force, so the three radial forces balance (tactile_adaptive_hand).
FORCE_SHARES = (1.0, 0.6104, 0.6104)
#: The rig the experiment needs (built by the three-finger rig's own work).
THREE_FINGER_RIG = packaged_rig("three_finger")

PARAMS = (
    Param("cylinder_mass", 0.052, "kg", "the cylinder without weights (paper: 52 g)", exclusive_minimum=0.0,
          maximum=0.5),
    Param("added_mass", None, "kg", "weight added to the cylinder: one run at this (default: the paper's four)",
          minimum=0.0, maximum=0.5, default_label="0, 0.1, 0.2, 0.3 kg"),
    Param("cylinder_friction", 0.8, "", "Coulomb mu of the paper-wrapped cylinder on the pads (assumed)",
          exclusive_minimum=0.0, maximum=2.0),
    Param("initial_force", 0.3, "N", "thumb force of the first contact, cylinders (paper: 0.3 N)",
          exclusive_minimum=0.0, maximum=THUMB_MAX_FORCE_N),
    Param("cop_average_frames", 3.0, "images", "length of the COP moving average before eq. 13 (the paper "
          "names the filter, not its length)", minimum=1.0, maximum=32.0),
    Param("slip_average_frames", 8.0, "images", "length of the moving average of e_S that eq. 20 compares "
          "with h_p (the paper names the average, not its length)", minimum=1.0, maximum=32.0),
    Param("cube", 1.0, "", "1: also run the slippery cube with both controllers (Fig. 15), 0: skip it",
          minimum=0.0, maximum=1.0),
    Param("cop_unit", 3.0, "mm", "length unit of the centre of pressure in eq. 13 and Table II's thresholds: "
          "the sensor's own, its taxel pitch (3 mm; the paper names no unit); 1 reads them in millimetres",
          exclusive_minimum=0.0, maximum=10.0),
    Param("dome_pads", 0.0, "", "1: domed fingertip pads (one contact inside the pad, the tactile image "
          "shifted by the layer's shear; they cannot hold the cube), 0: the model's flat pads",
          minimum=0.0, maximum=1.0),
    Param("cube_mass", 0.1, "kg", "mass of the slippery cube (assumed)", exclusive_minimum=0.0, maximum=0.5),
    Param("cube_friction", 0.2, "", "Coulomb mu of the powdered cube on the pads (assumed)",
          exclusive_minimum=0.0, maximum=2.0),
    Param("cube_initial_force", 1.0, "N", "thumb force of the first contact, cube (paper: 1.0 N)",
          exclusive_minimum=0.0, maximum=THUMB_MAX_FORCE_N),
    Param("lift_height", 0.04, "m", "how far the hand lifts the object (paper: 40 mm)", exclusive_minimum=0.0,
          maximum=0.1),
    Param("lift_start", 0.6, "s", "when the lift starts after the grasp (paper: 0.6 s)", minimum=0.1, maximum=5.0),
    Param("lift_time", 5.0, "s", "how long the lift takes (paper: 5 s)", exclusive_minimum=0.0, maximum=20.0),
    Param("duration", 16.0, "s", "cylinder run length from the grasp (paper: 16 s)", exclusive_minimum=0.0,
          maximum=60.0),
    Param("steady_from", 12.0, "s", "start of the window whose mean F_cmd is the steady value",
          exclusive_minimum=0.0, maximum=60.0),
    Param("cube_duration", 8.0, "s", "cube run length from the grasp", exclusive_minimum=0.0, maximum=60.0),
)


def added_masses(params: dict) -> tuple[float, ...]:
    return PAPER_ADDED_MASSES if params.get("added_mass") is None else (params["added_mass"],)


def validate(params: dict) -> None:
    """Refuse parameter sets that cannot show what the experiment checks, naming what to change."""
    for frames in ("cop_average_frames", "slip_average_frames"):
        if params[frames] != int(params[frames]):
            raise ValueError(f"{NAME}: --param {frames} must be a whole number of images, got {params[frames]:g}")
    if params["dome_pads"] not in (0.0, 1.0):
        raise ValueError(f"{NAME}: --param dome_pads must be 0 or 1, got {params['dome_pads']:g}")
    if params["cube"] not in (0.0, 1.0):
        raise ValueError(f"{NAME}: --param cube must be 0 or 1, got {params['cube']:g}")
    lift_end = params["lift_start"] + params["lift_time"]
    if lift_end >= params["duration"]:
        raise ValueError(f"{NAME}: the lift ends at lift_start + lift_time = {lift_end:g} s, not before "
                         f"duration {params['duration']:g} s: raise --param duration or shorten the lift")
    if not lift_end <= params["steady_from"] < params["duration"]:
        raise ValueError(f"{NAME}: --param steady_from {params['steady_from']:g} s must lie between the end of "
                         f"the lift ({lift_end:g} s) and duration ({params['duration']:g} s)")
    heaviest = params["cylinder_mass"] + max(added_masses(params))
    need = report.minimum_holding_force(heaviest, params["cylinder_friction"], FORCE_SHARES, GRAVITY)
    if need >= THUMB_MAX_FORCE_N:
        raise ValueError(f"{NAME}: holding {1e3 * heaviest:g} g at mu {params['cylinder_friction']:g} takes a "
                         f"thumb force of {need:.2f} N, not below the thumb's {THUMB_MAX_FORCE_N:g} N (Table I): "
                         f"lower --param added_mass/cylinder_mass or raise cylinder_friction")
    if params["cube"]:
        if params["cube_duration"] <= lift_end:
            raise ValueError(f"{NAME}: --param cube_duration {params['cube_duration']:g} s ends before the lift "
                             f"does ({lift_end:g} s): raise it")
        cube_need = report.minimum_holding_force(params["cube_mass"], params["cube_friction"], FORCE_SHARES, GRAVITY)
        if cube_need <= params["cube_initial_force"]:
            raise ValueError(f"{NAME}: the cube needs only {cube_need:.2f} N, which the initial "
                             f"{params['cube_initial_force']:g} N already gives, so the constant-force comparison "
                             f"would hold it too: raise --param cube_mass or lower cube_friction")
        if cube_need >= THUMB_MAX_FORCE_N:
            raise ValueError(f"{NAME}: the cube needs {cube_need:.2f} N, not below the thumb's "
                             f"{THUMB_MAX_FORCE_N:g} N: lower --param cube_mass or raise cube_friction")


def rig_available() -> bool:
    return THREE_FINGER_RIG.is_file()


async def run(ctx: ExperimentContext, params: dict) -> ExperimentResult:
    if not rig_available():
        raise ExperimentError(f"the three-finger rig is not available ({THREE_FINGER_RIG} does not exist): "
                              f"{NAME} runs on the third paper's hand only")
    from handbus.experiments.tactile_adaptive_rig import lift

    extras = added_masses(params)
    runs = [("cylinder", params["cylinder_mass"] + extra, params["cylinder_friction"], ADAPTIVE,
             params["initial_force"], params["duration"]) for extra in extras]
    if params["cube"]:
        runs += [("cube", params["cube_mass"], params["cube_friction"], law, params["cube_initial_force"],
                  params["cube_duration"]) for law in (EQ21, CONSTANT)]
    total = sum(r[5] for r in runs)
    done = 0.0
    traces = []
    for kind, mass, mu, law, initial, duration in runs:
        def progress(phase: str, fraction: float, done=done, duration=duration, kind=kind, mass=mass) -> None:
            ctx.progress(f"{kind} {1e3 * mass:g} g: {phase}", (done + fraction * duration) / total)
        traces.append(await lift(ctx, params, rig_path=THREE_FINGER_RIG, object_kind=kind, mass=mass, friction=mu, law=law,
                                 initial_force=initial, duration=duration, progress=progress))
        done += duration
    cylinders = [t for t in traces if t.object_kind == "cylinder"]
    cube = tuple(t for t in traces if t.object_kind == "cube") or None

    metrics, checks = report.evaluate_cylinders(cylinders, params["steady_from"])
    if cube is not None:
        cube_metrics, cube_checks = report.evaluate_cube(*cube)
        metrics["cube"] = cube_metrics
        checks += cube_checks
    simulated = sum(t.simulated_s for t in traces)
    metrics["simulated_s_per_run"] = {t.label: t.simulated_s for t in traces}
    ctx.progress("drawing the figure", 0.99)
    figure = report.plot(cylinders, cube, params["steady_from"], ctx.out_dir / f"{NAME}.png",
                         title=f"{NAME} (third paper, Figs. 13-15) on the emulated three-finger hand\n"
                               f"cylinder mu {params['cylinder_friction']:g}, initial thumb force "
                               f"{params['initial_force']:g} N, lift {1e3 * params['lift_height']:g} mm in "
                               f"{params['lift_time']:g} s from {params['lift_start']:g} s",
                         force_cap=THUMB_MAX_FORCE_N)
    ctx.progress("done", 1.0)
    return ExperimentResult(metrics=metrics, checks=checks, figure=figure, simulated_s=simulated)


EXPERIMENT = Experiment(
    name=NAME,
    paper="third paper, Figs. 13-15",
    summary="tactile slip sets the grasp force: steady force proportional to mass (52 g cylinder + 0-300 g); "
            "the slippery cube held where a constant force drops it",
    params=PARAMS,
    run=run,
    validate=validate,
)

