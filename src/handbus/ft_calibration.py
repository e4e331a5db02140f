"""F/T sensor calibration files: one TOML file per sensor, keyed by its serial number.

Shared by the host driver (counts -> wrench) and the emulated board (wrench -> counts, the
sensor's truth), which is why it lives in handbus and not in devices.

Format (docs/calibration.md has the full description)::

    serial = 10001                 # the u32 the board reports to READ_SERIAL
    model = "TFS12-25"
    adc_bits = 12
    adc_full_scale_volts = 5.0     # ADC input span, 0 V -> count 0, full scale -> 2^bits - 1
    gain_registers = [200, ...]    # 6 amp gain registers (gain = register / 100) the matrix was made at
    excitation_offset_volts = [2.5, ...]  # 6 amp outputs at zero load at those gains
    matrix = [[...6...], ...]      # 6 x 6: rows Fx Fy Fz [N] Mx My Mz [N*m], columns gauge 0..5 [per V]
    rated = [25, 25, 50, 0.3, 0.3, 0.3]   # optional: rated span per axis, for documentation

The host computes ``wrench = matrix @ ((counts * lsb - excitation_offset) / gain)`` where
``lsb = adc_full_scale_volts / 2**adc_bits`` and ``gain`` comes from the board's registers.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from handbus.errors import ConfigError

AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: Above this condition number a matrix amplifies a single count into nonsense: reject it.
MAX_CONDITION = 1e6


@dataclass(frozen=True)
class Calibration:
    serial: int
    model: str
    adc_bits: int
    adc_full_scale_volts: float
    gain_registers: tuple[int, ...]
    excitation_offset_volts: np.ndarray
    matrix: np.ndarray
    rated: tuple[float, ...] | None = None
    source: str = "<memory>"
    inverse: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        where = self.source
        if not isinstance(self.serial, int) or isinstance(self.serial, bool) or not 0 <= self.serial < 2**32:
            raise ConfigError(f"{where}: 'serial' must be an integer 0..2^32-1 (the board's READ_SERIAL value), got {self.serial!r}")
        if not isinstance(self.adc_bits, int) or not 8 <= self.adc_bits <= 24:
            raise ConfigError(f"{where}: 'adc_bits' must be an integer 8..24, got {self.adc_bits!r}")
        if not (isinstance(self.adc_full_scale_volts, (int, float)) and math.isfinite(self.adc_full_scale_volts) and self.adc_full_scale_volts > 0):
            raise ConfigError(f"{where}: 'adc_full_scale_volts' must be a positive number, got {self.adc_full_scale_volts!r}")
        if len(self.gain_registers) != 6 or not all(isinstance(g, int) and 1 <= g <= 65535 for g in self.gain_registers):
            raise ConfigError(f"{where}: 'gain_registers' must be 6 integers 1..65535, got {list(self.gain_registers)!r}")
        offset = _vector(self.excitation_offset_volts, 6, "excitation_offset_volts", where)
        matrix = _matrix(self.matrix, where)
        object.__setattr__(self, "excitation_offset_volts", offset)
        object.__setattr__(self, "matrix", matrix)
        object.__setattr__(self, "inverse", np.linalg.inv(matrix))

    @property
    def lsb_volts(self) -> float:
        return self.adc_full_scale_volts / (1 << self.adc_bits)

    @property
    def adc_max(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def gains(self) -> np.ndarray:
        return np.asarray(self.gain_registers, dtype=float) / 100.0

    def counts_to_wrench(self, counts: np.ndarray, gains: np.ndarray | None = None) -> np.ndarray:
        """Counts (6,) or (n, 6) -> wrench in N and N*m (before tare)."""
        g = self.gains if gains is None else gains
        signal = (np.asarray(counts, dtype=float) * self.lsb_volts - self.excitation_offset_volts) / g
        return signal @ self.matrix.T

    def wrench_to_volts(self, wrench: np.ndarray, gains: np.ndarray | None = None) -> np.ndarray:
        """Wrench -> amplified gauge voltages at the ADC input (the emulated board's chain)."""
        g = self.gains if gains is None else gains
        return (self.inverse @ np.asarray(wrench, dtype=float)) * g + self.excitation_offset_volts

    def count_resolution(self) -> np.ndarray:
        """Wrench change of one count on each gauge, diagonal terms: (6,) N or N*m per count."""
        return np.abs(np.diag(self.matrix)) * self.lsb_volts / self.gains


def _vector(value, n: int, name: str, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: '{name}' must be a list of {n} numbers") from None
    if arr.shape != (n,):
        raise ConfigError(f"{where}: '{name}' must have {n} values, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{where}: '{name}' contains NaN or infinity: {arr.tolist()}")
    return arr


def _matrix(value, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: 'matrix' must be 6 rows of 6 numbers (ragged or non-numeric rows)") from None
    if arr.shape != (6, 6):
        raise ConfigError(f"{where}: 'matrix' must be 6 x 6 (rows {', '.join(AXES)}; columns gauge 0..5), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = [f"row {AXES[r]} column {c}" for r, c in zip(*np.where(~np.isfinite(arr)))]
        raise ConfigError(f"{where}: 'matrix' contains NaN or infinity at {', '.join(bad)}")
    cond = np.linalg.cond(arr)
    if not math.isfinite(cond) or cond > MAX_CONDITION:
        raise ConfigError(f"{where}: 'matrix' is singular or nearly so (condition number {cond:.3g} > {MAX_CONDITION:g}); it cannot be a calibration")
    return arr


def load_calibration(path: str | Path) -> Calibration:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"calibration file not found: {path}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    required = ("serial", "adc_bits", "adc_full_scale_volts", "gain_registers", "excitation_offset_volts", "matrix")
    missing = [k for k in required if k not in data]
    if missing:
        raise ConfigError(f"{path}: missing key(s) {', '.join(missing)}")
    unknown = sorted(set(data) - set(required) - {"model", "rated"})
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {', '.join(unknown)}")
    rated = data.get("rated")
    return Calibration(
        serial=data["serial"], model=str(data.get("model", "")), adc_bits=data["adc_bits"],
        adc_full_scale_volts=data["adc_full_scale_volts"], gain_registers=tuple(data["gain_registers"]),
        excitation_offset_volts=data["excitation_offset_volts"], matrix=data["matrix"],
        rated=None if rated is None else tuple(float(r) for r in rated), source=str(path),
    )


def calibration_path(directory: str | Path, serial: int) -> Path:
    """Where the calibration of sensor ``serial`` lives in a calibration directory."""
    return Path(directory) / f"ft_{serial}.toml"


def find_calibration(directory: str | Path, serial: int) -> Calibration:
    path = calibration_path(directory, serial)
    if not path.is_file():
        raise ConfigError(f"no calibration for F/T sensor serial {serial}: expected {path} (run `handctl calibrate` or copy the manufacturer's file there)")
    cal = load_calibration(path)
    if cal.serial != serial:
        raise ConfigError(f"{path}: file is named for serial {serial} but says serial = {cal.serial}")
    return cal


def dump_calibration(cal: Calibration) -> str:
    """TOML text of a calibration, in the documented layout."""
    def row(v):
        return "[" + ", ".join(f"{x:.9g}" for x in v) + "]"
    lines = [
        f"serial = {cal.serial}",
        f'model = "{cal.model}"',
        f"adc_bits = {cal.adc_bits}",
        f"adc_full_scale_volts = {cal.adc_full_scale_volts:.9g}",
        f"gain_registers = [{', '.join(str(g) for g in cal.gain_registers)}]",
        f"excitation_offset_volts = {row(cal.excitation_offset_volts)}",
        "matrix = [",
        *[f"    {row(r)},  # {axis}" for r, axis in zip(cal.matrix, AXES)],
        "]",
    ]
    if cal.rated is not None:
        lines.append(f"rated = {row(cal.rated)}")
    return "\n".join(lines) + "\n"
