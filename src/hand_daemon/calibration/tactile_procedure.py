"""The tactile check of `handctl calibrate tactile`, on a brought-up rig in this process.

    baseline (pad unloaded, the driver's capture_baseline) -> an even pressure at two levels
    -> each taxel classified dead / stuck / saturated / ok (tactile_check)

Images arrive at 38.8 Hz; after each change of load the first ``settle`` whole images are
let go by (one may have been scanned half before the change).
"""

from __future__ import annotations

import asyncio
import sys

import numpy as np
from tqdm import tqdm

from handbus.protocol.tactile_layout import PRESSURE_LSB_PA

from hand_daemon.calibration.tactile_check import TaxelReport, classify

#: The two even test pressures, Pa: 30 and 60 kPa, a quarter and a half of the 127.5 kPa span.
LEVELS_PA = (30_000.0, 60_000.0)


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


async def check_tactile(rig, name: str, presser, *, images: int = 5, levels_pa=LEVELS_PA,
                        progress: bool = True) -> TaxelReport:
    array = rig.tactile(name)
    await presser.release()
    await collect_codes(array, 1, discard=1)            # let a possibly loaded image go by
    baseline_pa = await array.capture_baseline(images, progress=progress)
    levels = []
    for level in tqdm(levels_pa, desc=f"{name} load levels", file=sys.stderr, disable=not progress, leave=False):
        await presser.press(level)
        levels.append(await collect_codes(array, images, discard=2))
    await presser.release()
    return classify((baseline_pa / PRESSURE_LSB_PA)[None, :], levels)
