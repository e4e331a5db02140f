"""The tactile check of `handctl calibrate tactile`, on a rig in this process or through a daemon.

    baseline (pad unloaded, the driver's capture_baseline) -> an even pressure at two levels
    -> each taxel classified dead / stuck / saturated / ok (tactile_check)

The two levels are shares of the array's own span (255 codes x its LSB, READ_SCALE): a
fixed pressure would saturate a finer array (the three-finger hand's 125 Pa arrays span
31.9 kPa) or barely move a coarser one.

Images arrive at 38.8 Hz; after each change of load the first ``settle`` whole images are
let go by (one may have been scanned half before the change).

Where the images come from is a small interface (``LocalImages`` on a rig in this process,
``DaemonImages`` through a running daemon's ``tactile_capture``), so the same procedure and
the same classification run in every mode of the tool.
"""

from __future__ import annotations

import asyncio
import sys

import numpy as np
from tqdm import tqdm

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA

from handbus.calibration.tactile_check import CODE_MAX, ZERO_CODE, TaxelReport, classify, describe_scale

#: The two even test pressures, in codes: 60 and 120 of 255, about a quarter and a half of
#: the array's span (30 and 60 kPa on a 0.5 kPa array); clear of zero and of saturation.
LEVEL_CODES = (60, 120)


def level_pressures_pa(pressure_lsb_pa: float) -> tuple[float, ...]:
    """The test pressures (Pa) for an array of ``pressure_lsb_pa`` Pa per code."""
    return tuple(code * float(pressure_lsb_pa) for code in LEVEL_CODES)


#: The levels of a default (0.5 kPa) array: 30 and 60 kPa.
LEVELS_PA = level_pressures_pa(PRESSURE_LSB_PA)


class TactileCheckFailed(Exception):
    pass


async def collect_codes(array, n: int, *, discard: int = 1, timeout_s: float = 3.0) -> np.ndarray:
    """(n, 86) raw codes of the next ``n`` whole images after skipping ``discard``."""
    images: list[bytes] = []
    skipped = 0
    done = asyncio.get_running_loop().create_future()

    def on_image(image) -> None:
        nonlocal skipped
        if skipped < discard:
            skipped += 1
            return
        if len(images) < n:
            images.append(image.codes)
            if len(images) == n and not done.done():
                done.set_result(None)

    array.add_listener(on_image)
    try:
        await asyncio.wait_for(done, timeout_s + (n + discard) * 0.2)
    except asyncio.TimeoutError:
        raise TactileCheckFailed(f"{array.name}: got {len(images)} of {n} images: the stream stopped "
                                 f"(is the array streaming, the rig sending SYNC?)") from None
    finally:
        array.remove_listener(on_image)
    return np.array([np.frombuffer(c, dtype=np.uint8) for c in images], dtype=float)


def baseline_report(baseline_codes: np.ndarray, pressure_lsb_pa: float = PRESSURE_LSB_PA) -> TaxelReport:
    """What the unloaded images alone tell: the baseline and the taxels saturated already
    (dead and stuck need the pad pressed; ``response_pa`` is NaN: not measured)."""
    base = np.asarray(baseline_codes, dtype=float).reshape(-1)
    saturated = [int(t) for t in np.flatnonzero(base >= CODE_MAX - ZERO_CODE)]
    lsb = float(pressure_lsb_pa)
    return TaxelReport(base * lsb, np.full(base.shape, np.nan), saturated=saturated, pressure_lsb_pa=lsb)


def describe_baseline(report: TaxelReport) -> str:
    lines = [describe_scale(report),
             f"baseline: mean {report.baseline_pa.mean():.0f} Pa, largest {report.baseline_pa.max():.0f} Pa "
             f"(taxel {int(np.argmax(report.baseline_pa))})"]
    if report.saturated:
        lines.append(f"saturated (at code {CODE_MAX} even unloaded): taxel(s) {', '.join(map(str, report.saturated))}")
    else:
        lines.append("none saturated unloaded")
    lines.append("dead and stuck taxels not checked (--baseline-only: the pad was not pressed)")
    return "\n".join(lines)


class LocalImages:
    """Images from the driver of a rig brought up in this process (--direct, --sim)."""

    def __init__(self, rig, name: str, *, progress: bool = True):
        self.name = name
        self._array = rig.tactile(name)
        self._progress = progress

    @property
    def pressure_lsb_pa(self) -> float:
        """The driver's Pa per code (read from the array at bring-up)."""
        return self._array.pressure_lsb_pa

    async def baseline(self, n: int) -> np.ndarray:
        await collect_codes(self._array, 1, discard=1)      # let a possibly loaded image go by
        # The driver's own capture, so the baseline it subtracts is the one checked here.
        return await self._array.capture_baseline(n, progress=self._progress) / self.pressure_lsb_pa

    async def mean_codes(self, n: int) -> np.ndarray:
        return (await collect_codes(self._array, n, discard=2)).mean(axis=0)


class DaemonImages:
    """Images averaged by a running hand-daemon (its ``tactile_capture`` command), for the
    default mode of handctl calibrate tactile: the daemon owns the bus."""

    def __init__(self, daemon, name: str):
        self.name = name
        self._daemon = daemon
        #: Pa per code as the daemon's driver converts: known from the first capture's answer.
        self.pressure_lsb_pa = PRESSURE_LSB_PA

    async def mean_codes(self, n: int) -> np.ndarray:
        result = await self._daemon.request("tactile_capture", {"device": self.name, "images": n},
                                            timeout_s=20.0 + n * 0.25)
        # A daemon older than READ_SCALE does not say: its driver converted at the default.
        self.pressure_lsb_pa = float(result.get("pressure_lsb_pa", PRESSURE_LSB_PA))
        return np.asarray(result["mean"], dtype=float) / self.pressure_lsb_pa

    async def baseline(self, n: int) -> np.ndarray:
        return await self.mean_codes(n)


async def run_check(images, presser, *, n: int = 5, levels_pa=None, progress: bool = True,
                    baseline_only: bool = False) -> TaxelReport:
    """The check on a capture source ``images`` (LocalImages, DaemonImages: ``await
    baseline(n)`` and ``await mean_codes(n)``, each an (86,) mean raw code, and
    ``pressure_lsb_pa``, known once the baseline is in) with ``presser`` (load_appliers)
    pressing the pad between the captures. ``levels_pa`` (Pa) defaults to LEVEL_CODES of the
    array's own LSB. ``baseline_only``: no pressing, only the saturated taxels can be told
    (baseline_report)."""
    await presser.release()
    baseline = await images.baseline(n)
    lsb = images.pressure_lsb_pa
    if baseline_only:
        return baseline_report(baseline, lsb)
    if levels_pa is None:
        levels_pa = level_pressures_pa(lsb)
    levels = []
    for level in tqdm(levels_pa, desc=f"{images.name} load levels", file=sys.stderr, disable=not progress,
                      leave=False):
        await presser.press(level, pressure_lsb_pa=lsb)
        levels.append((await images.mean_codes(n))[None, :])
    await presser.release()
    return classify(baseline[None, :], levels, pressure_lsb_pa=lsb)


async def check_tactile(rig, name: str, presser, *, images: int = 5, levels_pa=None,
                        progress: bool = True) -> TaxelReport:
    """The whole check on a rig brought up in this process."""
    return await run_check(LocalImages(rig, name, progress=progress), presser, n=images, levels_pa=levels_pa,
                           progress=progress)
