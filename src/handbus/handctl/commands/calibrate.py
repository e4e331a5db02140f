"""handctl calibrate: tare and calibrate an F/T board, baseline and check a tactile array.

    handctl calibrate ft ft_left --sim --fit                 # the whole F/T calibration, emulated rig
    handctl calibrate ft ft_left --direct --rig rigs/reference.toml --matrix vendor_10001.toml
    handctl calibrate ft ft_left --fit                       # the same through a running daemon
    handctl calibrate ft ft_left --tare-only                 # through a running daemon: tare only
    handctl calibrate tactile tactile_left --sim --sim-dead-taxels 3,17 --sim-stuck-taxels 40
    handctl calibrate tactile tactile_left                   # through a running daemon (prompts)

F/T (docs/calibration.md, "handctl calibrate"): tare; tune the six gain registers so the
rated load (--rated-load, default the fourth paper's Table 1: Fx, Fy 25 N, Fz 50 N, Mx, My,
Mz 0.3 N*m) uses 70-95 % of each channel's ADC range without clipping; then the matrix:
fitted by least squares from known loads (--fit; residuals per axis and the condition
number are reported), a vendor's (--matrix FILE), or the current one; verify against known
loads per axis (applied vs measured, error in % of rated); write the calibration file
(--out; default out/calibration/ft_SERIAL.toml on an emulated rig, the rig's calibration
directory on a real one, the previous file kept as .bak). On an emulated rig the tool has
the known loads applied itself; on a real rig it asks for each one ("hang 5.099 kg pulling
along +Fz, then press Enter").

Through a running daemon (the default) the same procedure runs over MQTT: the daemon owns
the bus and does the board's part (raw counts: ft_capture; gain registers: ft_gains; tare);
under `hand-daemon --sim` it also applies the known loads in its emulator (sim_load), on a
real rig a person does when prompted. The new file is written here (a real rig's
calibration directory needs --rig, else out/calibration/) and installed in the daemon's
running driver (ft_calibration), which is then tared with it. --direct (stop the daemon
first) and --sim (an emulated rig in this process) run it without a daemon.

Tactile: the baseline (pad unloaded), then an even pressure at two levels; each taxel that
does not follow the load is reported dead (reads 0), stuck (a constant code) or saturated
(255 even unloaded). On the emulated rig (--sim) the tool presses the pad itself; on a real
rig, --direct or through a running daemon (the default, images averaged by the daemon's
tactile_capture command), it asks a person to press it ("press the whole pad evenly with
about 30 kPa ..., then press Enter"). --baseline-only takes the unloaded baseline alone: it
finds saturated taxels, not dead or stuck ones.

Exit status: 0 done (and verified / all taxels healthy), 1 verification failed or bad
taxels found or the rig failed, 2 bad input (said before anything moves).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput, Parser
from handbus.handctl.rig_modes import DAEMON, DIRECT, SIM, add_mode_arguments, check_node, mode_of, rig_spec_for

NAME = "calibrate"
HELP = "calibrate an F/T board (tare, gains, matrix, verify) or check a tactile array"
ORDER = 40

#: The daemon's ft_capture takes at most this many samples (and as many discarded) per request.
MAX_DAEMON_SAMPLES = 500


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sensor", required=True, metavar="SENSOR", parser_class=Parser)
    ft = sub.add_parser("ft", help="F/T board: tare, gains, matrix (fit or vendor), verify, file",
                        description="Calibrate an F/T board: tare, gain tuning, matrix (fit or vendor), verify, "
                                    "file; through a running daemon (the default; a --sim daemon applies the "
                                    "loads, on a real rig you do when asked), --direct or --sim.")
    ft.add_argument("name", metavar="NAME", help="the F/T board's node name in the rig file (ft_left)")
    add_mode_arguments(ft)
    ft.add_argument("--rated-load", type=float, nargs=6, metavar=("FX", "FY", "FZ", "MX", "MY", "MZ"),
                    help="rated load per axis, N and N*m (default 25 25 50 0.3 0.3 0.3, fourth paper Table 1)")
    which = ft.add_mutually_exclusive_group()
    which.add_argument("--fit", action="store_true",
                       help="fit the matrix by least squares from known loads (the default plan, or --load)")
    which.add_argument("--matrix", type=Path, metavar="VENDOR.toml",
                       help="use the matrix of this calibration file (the vendor's, in docs/calibration.md format)")
    ft.add_argument("--load", action="append", default=[], metavar="AXIS=V,...",
                    help="a known load for --fit, e.g. Fz=20 or Fx=10,My=0.05 (N, N*m); repeat; replaces "
                         "the default plan (each axis at +-60%% of rated, plus two mixed loads)")
    ft.add_argument("--keep-gains", action="store_true", help="do not tune the gain registers")
    ft.add_argument("--tare-only", action="store_true", help="only tare the board")
    ft.add_argument("--no-verify", action="store_true", help="skip the verification against known loads")
    ft.add_argument("--out", type=Path, metavar="FILE", help="where to write the calibration file")
    ft.add_argument("--samples", type=int, default=40, metavar="N",
                    help="samples averaged per load (default 40; at most 500 through a daemon)")
    ft.add_argument("--settle", type=int, default=10, metavar="N",
                    help="samples let go by after each load change (default 10)")
    ft.add_argument("--no-progress", action="store_true", help="no progress bars")

    tac = sub.add_parser("tactile", help="tactile array: baseline, dead and stuck taxels",
                         description="Baseline a tactile array and find dead or stuck taxels: through a running "
                                     "daemon (the default; you press the pad when asked), --direct (you press "
                                     "it) or --sim (the tool presses the emulated pad).")
    tac.add_argument("name", metavar="NAME", help="the tactile array's node name in the rig file (tactile_left)")
    add_mode_arguments(tac)
    tac.add_argument("--images", type=int, default=5, metavar="N", help="images averaged per level (default 5)")
    tac.add_argument("--baseline-only", action="store_true",
                     help="only the unloaded baseline (finds saturated taxels; dead and stuck need the pad pressed)")
    tac.add_argument("--sim-dead-taxels", metavar="I,J,...", help="--sim only: make these taxels dead (read 0)")
    tac.add_argument("--sim-stuck-taxels", metavar="I,J,...[:CODE]",
                     help="--sim only: make these taxels stuck at CODE (default 255, saturated)")
    tac.add_argument("--out", type=Path, metavar="FILE.json", help="write the baseline and the bad taxels as JSON")
    tac.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args) -> int:
    if args.sensor == "ft":
        return _run_ft(args)
    return _run_tactile(args)


# -- F/T --------------------------------------------------------------------------------------
def _ft_plan(args):
    """The plan from the flags, or BadInput (before anything is opened or moves)."""
    from handbus.errors import ConfigError
    from handbus.ft_calibration import load_calibration
    from handbus.calibration.ft_matrix_fit import DegenerateLoads, check_load_set
    from handbus.calibration.ft_procedure import FtCalibrationPlan
    from handbus.calibration.load_plans import RATED, check_rated, fit_plan, parse_load, wrench_matrix

    try:
        rated = check_rated(args.rated_load) if args.rated_load else RATED
    except ValueError as exc:
        raise BadInput(f"--rated-load: {exc}") from None
    if args.samples < 1 or args.settle < 0:
        raise BadInput(f"--samples must be >= 1 and --settle >= 0 (got {args.samples}, {args.settle})")
    if args.load and not args.fit:
        raise BadInput("--load gives the known loads of a matrix fit: add --fit")
    plan = FtCalibrationPlan(rated=rated, samples=args.samples, settle=args.settle,
                             tune_gains=not args.keep_gains)
    if args.fit:
        try:
            loads = [parse_load(text) for text in args.load] if args.load else fit_plan(rated)
        except ValueError as exc:
            raise BadInput(str(exc)) from None
        for load in loads:
            over = [f"{a} {v:g}" for a, v, r in zip(("Fx", "Fy", "Fz", "Mx", "My", "Mz"), load.wrench, rated)
                    if abs(v) > r]
            if over:
                raise BadInput(f"--load {load.name}: {', '.join(over)} exceeds the rated load {list(rated)}; the "
                               f"gains are tuned for the rated load, so a larger one would clip")
        try:
            check_load_set(wrench_matrix(loads), rated)
        except DegenerateLoads as exc:
            raise BadInput(f"--fit: {exc}") from None
        plan.matrix, plan.fit_loads = "fit", loads
    elif args.matrix is not None:
        try:
            plan.vendor = load_calibration(args.matrix)
        except ConfigError as exc:
            raise BadInput(f"--matrix: {exc}") from None
        plan.matrix = "vendor"
    return plan


def _run_ft(args) -> int:
    mode = mode_of(args)
    spec = rig_spec_for(args)
    node = check_node(spec, args.name, ("ft_board",), "F/T board") if spec is not None else None
    plan = None if args.tare_only else _ft_plan(args)
    if (plan is not None and plan.vendor is not None and node is not None and node.serial is not None
            and plan.vendor.serial != node.serial):
        raise BadInput(f"--matrix {args.matrix}: the file is for sensor serial {plan.vendor.serial}, but "
                       f"'{args.name}' is serial {node.serial} in {spec.source}")
    if mode == DAEMON:
        if args.samples > MAX_DAEMON_SAMPLES or args.settle > MAX_DAEMON_SAMPLES:
            raise BadInput(f"--samples and --settle are at most {MAX_DAEMON_SAMPLES} through a daemon (its "
                           f"ft_capture limit), got {args.samples} and {args.settle}")
        return asyncio.run(_ft_through_daemon(args, spec, node, plan))
    return asyncio.run(_ft_local(args, mode, node, plan))


async def _ft_through_daemon(args, spec, node, plan) -> int:
    """The same procedure through a running hand-daemon: its ft_info/ft_capture/ft_gains/tare
    commands reach the board (DaemonBoard), the loads come from its emulator (sim_load) when
    it runs --sim, else from a person (prompts); the new file is written here and installed in
    the daemon's driver (ft_calibration), then the sensor is tared with it."""
    from handbus.calibration.ft_procedure import CalibrationFailed, DaemonBoard, FtCalibrator
    from handbus.calibration.load_appliers import DaemonSimLoads, NoOperator, PromptedLoads
    from handbus.handctl.rig_modes import daemon_client
    from handbus.handctl.tools.daemon_client import DaemonError

    async with daemon_client(args, spec) as daemon:
        try:
            board = await DaemonBoard(daemon, args.name).load()
        except DaemonError as exc:
            if exc.code in ("unknown_device", "bad_params"):
                raise BadInput(str(exc)) from None
            raise
        if plan is None:
            result = await daemon.request("tare", {"device": args.name, "samples": 100})
            print(f"{args.name}: tared through the daemon of rig '{daemon.rig}': "
                  f"{', '.join(f'{v:+.4g}' for v in result['offset'])} (N, N*m)")
            return EXIT_PASSED
        if plan.vendor is not None and plan.vendor.serial != board.serial:
            raise BadInput(f"--matrix {args.matrix}: the file is for sensor serial {plan.vendor.serial}, but "
                           f"'{args.name}' of rig '{daemon.rig}' is serial {board.serial}")
        emulated = board.emulated
        applier = DaemonSimLoads(daemon, args.name) if emulated else PromptedLoads()
        print(f"{args.name}: calibrating through the daemon of rig '{daemon.rig}'"
              f"{' (emulated: the daemon applies the loads)' if emulated else ''}")
        try:
            result = await FtCalibrator(board, applier, plan, progress=not args.no_progress).run(
                do_verify=not args.no_verify)
        except (CalibrationFailed, NoOperator, DaemonError) as exc:
            print(f"handctl: calibrate ft {args.name}: {exc}", file=sys.stderr)
            if emulated:
                with contextlib.suppress(Exception):     # the load off; the failure is what to report
                    await applier.remove()
            return EXIT_FAILED
        out = _default_out(args, SIM if emulated else DIRECT, node, spec, result.calibration.serial)
        path = _report_and_write(args, plan, result, out)
        if path is None:
            return EXIT_FAILED
        installed = await daemon.request("ft_calibration", {"device": args.name,
                                                            "calibration": path.read_text(encoding="utf-8")})
        await applier.remove()
        tare = await daemon.request("tare", {"device": args.name, "samples": 100})
    print(f"installed in the daemon's driver of {args.name} (serial {installed['serial']}, gain registers "
          f"{installed['gain_registers']}) and tared with it: {', '.join(f'{v:+.4g}' for v in tare['offset'])}")
    return EXIT_PASSED


def _default_out(args, mode: str, node, spec, serial: int) -> Path:
    """--out, else out/calibration/ft_SERIAL.toml for an emulated rig, else the rig file's
    calibration (the node's file or ft_SERIAL.toml in its calibration directory). Through a
    daemon of a real rig without --rig the rig file is unknown here: out/calibration/ too."""
    from handbus.ft_calibration import calibration_path

    if args.out is not None:
        return args.out
    if mode == SIM or spec is None:
        if mode != SIM:
            print("(no --rig given: writing to out/calibration/; copy it into the rig's calibration directory "
                  "or give --rig / --out)")
        return Path("out") / "calibration" / f"ft_{serial}.toml"
    return node.calibration if node.calibration is not None else calibration_path(spec.calibration_dir, serial)


def _report_and_write(args, plan, result, out: Path) -> Path | None:
    """Print the fit, the matrix source and the verification; write the file unless the
    verification failed (then None)."""
    from handbus.calibration.ft_procedure import fit_report, write_calibration
    from handbus.calibration.ft_verify import table

    if result.fit is not None:
        print(fit_report(result.fit, plan.rated))
    elif plan.matrix == "vendor":
        print(f"matrix: from {args.matrix}")
    else:
        print("matrix: kept the current calibration's (give --fit or --matrix to replace it)")
    if result.verification is not None:
        print(table(result.verification))
        if not result.verification.passed:
            print(f"verification failed on {', '.join(result.verification.failing_axes())}: calibration NOT written",
                  file=sys.stderr)
            return None
    path = write_calibration(result.calibration, out)
    print(f"wrote {path} (gain registers {list(result.registers)})")
    return path


async def _ft_local(args, mode: str, node, plan) -> int:
    from handbus.calibration.ft_procedure import CalibrationFailed, FtCalibrator, FtCalibrationPlan, LocalBoard
    from handbus.calibration.load_appliers import EmulatedFtLoads, NoOperator, PromptedLoads
    from handbus.handctl.rig_modes import local_rig

    progress = not args.no_progress
    async with local_rig(args, f"handctl calibrate ft {args.name}") as local:
        applier = EmulatedFtLoads(local.emu, node) if local.emulated else PromptedLoads()
        try:
            async with local.rig.ticking():
                calibrator = FtCalibrator(LocalBoard(local.rig, args.name), applier, plan or FtCalibrationPlan(),
                                          progress=progress)
                if plan is None:
                    tare = await calibrator.tare()
                    print(f"{args.name}: tare {', '.join(f'{v:+.4g}' for v in tare)} (N, N*m)")
                    return EXIT_PASSED
                result = await calibrator.run(do_verify=not args.no_verify)
        except (CalibrationFailed, NoOperator) as exc:
            print(f"handctl: calibrate ft {args.name}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            applier.close()
        out = _default_out(args, mode, node, local.spec, result.calibration.serial)
    return EXIT_PASSED if _report_and_write(args, plan, result, out) is not None else EXIT_FAILED


# -- tactile ----------------------------------------------------------------------------------
def _taxels(text: str, flag: str) -> tuple[list[int], int | None]:
    head, _, code = text.partition(":")
    try:
        idx = [int(t) for t in head.split(",") if t.strip()]
        value = int(code) if code else None
    except ValueError:
        raise BadInput(f"{flag} {text!r}: give taxel numbers separated by commas (0..85), e.g. 3,17") from None
    bad = [i for i in idx if not 0 <= i < 86] + ([] if value is None or 0 <= value <= 255 else [value])
    if not idx or bad:
        raise BadInput(f"{flag} {text!r}: taxels are 0..85 and a stuck code 0..255")
    return idx, value


def _run_tactile(args) -> int:
    mode = mode_of(args)
    if (args.sim_dead_taxels or args.sim_stuck_taxels) and mode != SIM:
        raise BadInput("--sim-dead-taxels and --sim-stuck-taxels inject faults into the emulator: only with --sim")
    if not 1 <= args.images <= 200:
        raise BadInput(f"--images must be 1..200 (the daemon's tactile_capture limit), got {args.images}")
    spec = rig_spec_for(args)
    if mode == DAEMON:
        if spec is not None:        # else the daemon checks the name (unknown_device)
            check_node(spec, args.name, ("tactile_array",), "tactile array")
        return asyncio.run(_tactile_through_daemon(args, spec))
    node = check_node(spec, args.name, ("tactile_array",), "tactile array")
    dead = _taxels(args.sim_dead_taxels, "--sim-dead-taxels")[0] if args.sim_dead_taxels else []
    stuck, code = _taxels(args.sim_stuck_taxels, "--sim-stuck-taxels") if args.sim_stuck_taxels else ([], None)
    return asyncio.run(_tactile_local(args, node, dead, stuck, code))


async def _tactile_through_daemon(args, spec) -> int:
    from handbus.calibration.load_appliers import NoOperator, PromptedPadPressure
    from handbus.calibration.tactile_check import TactileCheckError
    from handbus.calibration.tactile_procedure import DaemonImages, run_check
    from handbus.handctl.rig_modes import daemon_client
    from handbus.handctl.tools.daemon_client import DaemonError

    presser = PromptedPadPressure()
    async with daemon_client(args, spec) as daemon:
        try:
            report = await run_check(DaemonImages(daemon, args.name), presser, n=args.images,
                                     progress=not args.no_progress, baseline_only=args.baseline_only)
        except DaemonError as exc:
            if exc.code in ("unknown_device", "bad_params"):
                raise BadInput(str(exc)) from None
            raise
        except (TactileCheckError, NoOperator) as exc:
            print(f"handctl: calibrate tactile {args.name}: {exc}", file=sys.stderr)
            return EXIT_FAILED
    print(f"{args.name} (through the daemon of rig '{daemon.rig}'):")
    return _tactile_report(args, report)


async def _tactile_local(args, node, dead, stuck, code) -> int:
    from handbus.calibration.load_appliers import (EmulatedPadPressure, NoOperator, PromptedPadPressure)
    from handbus.calibration.tactile_check import TactileCheckError
    from handbus.calibration.tactile_procedure import LocalImages, TactileCheckFailed, run_check
    from handbus.handctl.rig_modes import local_rig

    async with local_rig(args, f"handctl calibrate tactile {args.name}") as local:
        if local.emulated:
            firmware = local.emu.host.node(node.name)
            if dead:
                firmware.dead_taxels(dead)
            if stuck:
                firmware.stuck_taxels(stuck, *(() if code is None else (code,)))
            presser = EmulatedPadPressure(local.emu, node)
        else:
            presser = PromptedPadPressure()
        try:
            async with local.rig.ticking():
                images = LocalImages(local.rig, args.name, progress=not args.no_progress)
                report = await run_check(images, presser, n=args.images, progress=not args.no_progress,
                                         baseline_only=args.baseline_only)
        except (TactileCheckFailed, TactileCheckError, NoOperator) as exc:
            print(f"handctl: calibrate tactile {args.name}: {exc}", file=sys.stderr)
            return EXIT_FAILED
        finally:
            presser.close()
    print(f"{args.name}:")
    return _tactile_report(args, report)


def _tactile_report(args, report) -> int:
    from handbus.calibration.tactile_check import describe
    from handbus.calibration.tactile_procedure import describe_baseline

    print(describe_baseline(report) if args.baseline_only else describe(report))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({
            "array": args.name, "pressure_lsb_pa": report.pressure_lsb_pa,
            "baseline_pa": [round(float(v), 1) for v in report.baseline_pa],
            "checked": "baseline" if args.baseline_only else "baseline and load response",
            "dead": report.dead, "stuck": [{"taxel": t, "code": c} for t, c in report.stuck],
            "saturated": report.saturated}, indent=1) + "\n")
        print(f"wrote {args.out}")
    return EXIT_PASSED if report.healthy else EXIT_FAILED
