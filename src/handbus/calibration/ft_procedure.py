"""The F/T calibration procedure of `handctl calibrate ft`, on a brought-up rig in this process.

    tare -> tune the six gains (probe the rated loads, propose, write, check)
         -> the matrix: fitted from known loads (--fit), a vendor's (--matrix), or the current one
         -> the calibration (tuned gains, zero-load outputs at those gains, the matrix)
         -> verify it against known loads, per axis -> the file

Every measurement is the mean of ``samples`` board samples taken after ``settle`` samples
were let go by (the sensor settling under a new load), all samples counted, saturated ones
included: a clipped channel is what the gain tuning must see. The rig keeps stepping in the
background all along (``rig.ticking()`` in lock-step).

The math lives in ft_gain_tuning, ft_matrix_fit and ft_verify; the loads and who applies
them in load_plans and load_appliers. This module only runs the steps in order and talks to
the board through a small "board access" object, so the procedure is one whichever way the
board is reached:

- ``LocalBoard``: the driver of a rig brought up in this process (--direct, --sim): stop the
  stream, write the gain registers, start again; samples from the driver's listeners.
- ``DaemonBoard``: a running hand-daemon's commands over MQTT (ft_info, ft_capture, ft_gains,
  tare): the daemon owns the bus and does the same on its driver.

Both have ``name``, ``serial``, ``calibration``, ``gain_registers`` and ``await measure(n,
discard=)``, ``await write_gains(registers)``, ``await tare(n, progress=)``.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from handbus.ft_calibration import AXES, Calibration

from handbus.calibration import ft_gain_tuning as gains_math
from handbus.calibration.ft_matrix_fit import FitResult, fit_matrix
from handbus.calibration.ft_verify import Verification, verify
from handbus.calibration.load_plans import RATED, KnownLoad, gain_plan, verify_plan, wrench_matrix

#: Gain probes before giving up (each clipped probe halves the clipped channels' gains).
MAX_PROBES = 8
TARE_SAMPLES = 100


class CalibrationFailed(Exception):
    """The procedure cannot go on; the message says why and what to do."""


@dataclass
class Measurement:
    counts: np.ndarray       # (n, 6)
    saturated: np.ndarray    # (n, 6) bool

    @property
    def mean_counts(self) -> np.ndarray:
        return self.counts.mean(axis=0)

    @property
    def clipped(self) -> np.ndarray:
        return self.saturated.any(axis=0)


@dataclass
class FtCalibrationPlan:
    """What to do. ``matrix``: "fit", "vendor" (``vendor`` given) or "keep" (the board's file)."""

    rated: tuple[float, ...] = RATED
    matrix: str = "keep"
    vendor: Calibration | None = None
    fit_loads: list[KnownLoad] = field(default_factory=list)
    verify_loads: list[KnownLoad] | None = None
    samples: int = 40
    settle: int = 10
    tune_gains: bool = True


@dataclass
class FtCalibrationResult:
    tare: np.ndarray
    old_registers: tuple[int, ...]
    registers: tuple[int, ...]
    utilisation: np.ndarray | None
    fit: FitResult | None
    calibration: Calibration
    verification: Verification | None


async def collect(board, n: int, *, discard: int = 0, timeout_s: float = 2.0) -> Measurement:
    """The next ``n`` samples of ``board`` (all of them, saturated too) after skipping ``discard``."""
    counts, saturated = [], []
    done = asyncio.get_running_loop().create_future()
    skipped = 0

    def on_sample(sample) -> None:
        nonlocal skipped
        if skipped < discard:
            skipped += 1
            return
        if len(counts) < n:
            counts.append(sample.counts)
            saturated.append(sample.saturated)
            if len(counts) == n and not done.done():
                done.set_result(None)

    board.add_listener(on_sample, valid_only=False)
    try:
        await asyncio.wait_for(done, timeout_s + (n + discard) * 0.2)
    except asyncio.TimeoutError:
        raise CalibrationFailed(f"{board.name}: got {len(counts)} of {n} samples: the stream stopped "
                                f"(is the board streaming, the rig sending SYNC?)") from None
    finally:
        board.remove_listener(on_sample)
    return Measurement(np.asarray(counts, dtype=float), np.asarray(saturated, dtype=bool))


class LocalBoard:
    """Board access to the F/T board ``name`` of a rig brought up in this process."""

    def __init__(self, rig, name: str):
        self.name = name
        self._rig = rig
        self._board = rig.ft(name)
        self._node = rig.spec.node(name)

    @property
    def serial(self) -> int:
        return self._board.serial

    @property
    def calibration(self) -> Calibration:
        return self._board.calibration

    @property
    def gain_registers(self) -> tuple[int, ...]:
        return tuple(self._board.gain_registers)

    async def measure(self, n: int, *, discard: int = 0) -> Measurement:
        return await collect(self._board, n, discard=discard)

    async def write_gains(self, registers: tuple[int, ...]) -> None:
        await self._board.write_gains(registers, sync=self._rig.ft_samples_on_sync(self._node))

    async def tare(self, n: int, *, progress: bool = True) -> np.ndarray:
        return await self._board.tare(n, progress=progress)


class DaemonBoard:
    """Board access to the F/T board ``name`` through a running hand-daemon (``daemon``: a
    connected handbus.handctl.tools.daemon_client.DaemonClient). ``await load()`` first: it
    fetches the serial, the gains and the calibration the daemon converts with (ft_info)."""

    def __init__(self, daemon, name: str):
        self.name = name
        self._daemon = daemon
        self.serial: int | None = None
        self.calibration: Calibration | None = None
        self.gain_registers: tuple[int, ...] = ()
        self.emulated = False            # the daemon runs --sim: its emulator can apply loads

    async def load(self) -> "DaemonBoard":
        from handbus.calibration.calibration_text import calibration_from_toml

        info = await self._daemon.request("ft_info", {"device": self.name})
        self.serial = int(info["serial"])
        self.gain_registers = tuple(int(g) for g in info["gain_registers"])
        self.calibration = calibration_from_toml(info["calibration"], source=info.get("calibration_source", "daemon"))
        self.emulated = bool(info.get("sim"))
        return self

    async def measure(self, n: int, *, discard: int = 0) -> Measurement:
        result = await self._daemon.request("ft_capture", {"device": self.name, "samples": n, "discard": discard},
                                            timeout_s=20.0 + (n + discard) * 0.05)
        self.gain_registers = tuple(int(g) for g in result["gain_registers"])
        return Measurement(np.asarray(result["counts"], dtype=float).reshape(-1, 6),
                           np.asarray(result["saturated"], dtype=bool).reshape(-1, 6))

    async def write_gains(self, registers: tuple[int, ...]) -> None:
        result = await self._daemon.request("ft_gains", {"device": self.name, "registers": [int(r) for r in registers]},
                                            timeout_s=20.0)
        self.gain_registers = tuple(int(g) for g in result["gain_registers"])

    async def tare(self, n: int, *, progress: bool = True) -> np.ndarray:
        result = await self._daemon.request("tare", {"device": self.name, "samples": n}, timeout_s=20.0 + n * 0.05)
        return np.asarray(result["offset"], dtype=float)


class FtCalibrator:
    """Runs the plan on ``board`` (a board access: LocalBoard or DaemonBoard, see the module doc)."""

    def __init__(self, board, applier, plan: FtCalibrationPlan, *,
                 progress: bool = True, report: Callable[[str], None] = print):
        self.board = board
        self.applier = applier
        self.plan = plan
        self.progress = progress
        self.report = report

    # -- small steps ------------------------------------------------------------------------
    def _bar(self, total: int, what: str):
        from handbus.progress import Progress
        return Progress(f"{self.board.name} {what}", total=total, unit="load", enabled=self.progress, leave=False)

    async def _measure(self, load: KnownLoad | None) -> Measurement:
        if load is None or not any(load.wrench):
            await self.applier.remove()
        else:
            await self.applier.apply(load)
        return await self.board.measure(self.plan.samples, discard=self.plan.settle)

    async def _measure_all(self, loads: list[KnownLoad], what: str) -> tuple[Measurement, list[Measurement]]:
        """The zero load, then each load, then the zero again: (zero, per-load)."""
        bar = self._bar(len(loads) + 1, what)
        try:
            zero = await self._measure(None)
            bar.update()
            out = []
            for load in loads:
                bar.set_phase(load.name)
                out.append(await self._measure(load))
                bar.update()
        finally:
            bar.close()
        await self.applier.remove()
        return zero, out

    async def _write_gains(self, registers: tuple[int, ...]) -> None:
        await self.board.write_gains(tuple(int(r) for r in registers))

    async def tare(self) -> np.ndarray:
        await self.applier.remove()
        # skip what is still in flight from a previous state before averaging
        await self.board.measure(1, discard=self.plan.settle)
        return await self.board.tare(TARE_SAMPLES, progress=self.progress)

    # -- the gains --------------------------------------------------------------------------
    async def tune_gains(self) -> tuple[tuple[int, ...], np.ndarray]:
        """Registers that put the rated loads at ~85 % of each channel's room, and the
        utilisation measured at them (checked to be in the 70-95 % window)."""
        loads = gain_plan(self.plan.rated)
        registers = tuple(self.board.gain_registers)
        checked = None
        for attempt in range(1, MAX_PROBES + 1):
            zero, loaded = await self._measure_all(loads, f"gain probe {attempt}")
            probe = gains_math.Probe(zero.mean_counts, np.array([m.mean_counts for m in loaded]),
                                     np.array([m.clipped for m in loaded]) | zero.clipped, registers)
            used = gains_math.utilisation(probe)
            if checked is not None and gains_math.within_window(used) and not probe.saturated.any():
                return registers, used
            try:
                proposal = gains_math.propose_gains(probe)
            except gains_math.GainTuningError as exc:
                raise CalibrationFailed(f"{self.board.name}: {exc}") from None
            if proposal.retry:
                self.report(f"  gain probe {attempt}: channel(s) {', '.join(map(str, proposal.clipped))} clipped "
                            f"at registers {list(registers)}; halving them to {list(proposal.registers)}")
            else:
                self.report(f"  gain probe {attempt}: utilisation {_percent(used)} at {list(registers)} -> "
                            f"registers {list(proposal.registers)} (aiming at {gains_math.TARGET:.0%})")
                checked = proposal
            registers = proposal.registers
            await self._write_gains(registers)
        raise CalibrationFailed(f"{self.board.name}: the gains did not settle within {MAX_PROBES} probes "
                                f"(last utilisation {_percent(used)}): is the load repeatable?")

    # -- the matrix -------------------------------------------------------------------------
    def _signals(self, zero: Measurement, loaded: list[Measurement], cal: Calibration) -> np.ndarray:
        """Gauge signals (V before the amplifier) of each load relative to the zero load."""
        gains = np.asarray(self.board.gain_registers, dtype=float) / 100.0
        return np.array([(m.mean_counts - zero.mean_counts) * cal.lsb_volts / gains for m in loaded])

    async def fit(self, cal: Calibration) -> FitResult:
        loads = self.plan.fit_loads
        zero, loaded = await self._measure_all(loads, "fit loads")
        clipped = [ld.name for ld, m in zip(loads, loaded) if m.clipped.any()]
        if clipped:
            raise CalibrationFailed(f"{self.board.name}: the sensor clipped under {', '.join(clipped)}: use "
                                    f"smaller fit loads (or tune the gains first, without --keep-gains)")
        return fit_matrix(self._signals(zero, loaded, cal), wrench_matrix(loads), self.plan.rated)

    # -- verify -----------------------------------------------------------------------------
    async def verify(self, cal: Calibration) -> Verification:
        loads = self.plan.verify_loads if self.plan.verify_loads is not None else verify_plan(self.plan.rated)
        zero, loaded = await self._measure_all(loads, "verify")
        gains = np.asarray(self.board.gain_registers, dtype=float) / 100.0
        tare = cal.counts_to_wrench(zero.mean_counts, gains)
        measured = np.array([cal.counts_to_wrench(m.mean_counts, gains) - tare for m in loaded])
        return verify([ld.name for ld in loads], wrench_matrix(loads), measured, self.plan.rated)

    # -- all of it --------------------------------------------------------------------------
    async def run(self, *, do_verify: bool = True) -> FtCalibrationResult:
        board, plan = self.board, self.plan
        current = board.calibration
        old = tuple(board.gain_registers)
        self.report(f"{board.name}: sensor serial {board.serial}, {self.applier.description}")
        tare = await self.tare()
        self.report(f"tare: {_wrench(tare)}")
        used = None
        registers = old
        if plan.tune_gains:
            registers, used = await self.tune_gains()
            self.report(f"gains: registers {list(old)} -> {list(registers)}; rated load uses {_percent(used)} "
                        f"of each channel's range (window {gains_math.WINDOW[0]:.0%}-{gains_math.WINDOW[1]:.0%}), "
                        f"no clipping")
            tare = await self.tare()
        zero = await self._measure(None)
        if zero.clipped.any():
            raise CalibrationFailed(f"{board.name}: channel(s) {list(np.flatnonzero(zero.clipped))} clip with no "
                                    f"load: the amplifier offset is at a rail (check the sensor)")
        offsets = zero.mean_counts * current.lsb_volts
        fit = None
        if plan.matrix == "fit":
            fit = await self.fit(current)
            matrix = fit.matrix
        elif plan.matrix == "vendor":
            matrix = plan.vendor.matrix
        else:
            matrix = current.matrix
        cal = Calibration(serial=board.serial, model=(plan.vendor.model if plan.vendor else current.model),
                          adc_bits=current.adc_bits, adc_full_scale_volts=current.adc_full_scale_volts,
                          gain_registers=tuple(registers), excitation_offset_volts=offsets, matrix=matrix,
                          rated=tuple(plan.rated), source="handctl calibrate")
        verification = await self.verify(cal) if do_verify else None
        return FtCalibrationResult(tare, old, tuple(registers), used, fit, cal, verification)


def _percent(values) -> str:
    return "[" + ", ".join(f"{v:.0%}" for v in values) + "]"


def _wrench(w) -> str:
    return ", ".join(f"{a} {v:+.4g}" for a, v in zip(AXES, w))


def fit_report(fit: FitResult, rated) -> str:
    lines = [f"matrix fitted by least squares from {fit.loads} loads ({fit.dof} degrees of freedom per axis), "
             f"condition number {fit.condition:.3g}",
             f"{'axis':<4} {'residual rms':>13} {'largest':>11} {'% of rated':>11}"]
    for i, axis in enumerate(AXES):
        lines.append(f"{axis:<4} {fit.residual_rms[i]:>13.3g} {fit.residual_max[i]:>11.3g} "
                     f"{100 * fit.residual_max[i] / rated[i]:>10.3f}%")
    return "\n".join(lines)


def write_calibration(cal: Calibration, path: Path) -> Path:
    """Write ``cal`` in the documented TOML layout (a previous file is kept as .bak)."""
    from handbus.ft_calibration import dump_calibration, load_calibration

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.replace(path.with_suffix(path.suffix + ".bak"))
    header = ("# Written by handctl calibrate ft (docs/calibration.md): gains tuned for the rated loads,\n"
              "# zero-load outputs measured at those gains.\n")
    path.write_text(header + dump_calibration(cal), encoding="utf-8")
    load_calibration(path)   # what was written must load back (the format's own checks)
    return path
