"""Where an emulated sensor gets its truth from: the MuJoCo world, or a stand-in for tests.

A sensor node never touches the world directly; it asks a small source object for the true
physical quantity at the current simulated time. That keeps the firmware testable without
MuJoCo and lets a test script any load history it likes.

- ``WrenchSource``: ``source(sim_time) -> (6,)`` wrench in the sensor frame, N and N*m,
  ordered Fx Fy Fz Mx My Mz.
- ``PressureSource``: ``source(sim_time) -> (86,)`` taxel pressures in Pa, in the taxel
  order of ``handbus.protocol.tactile_layout``.

World-backed sources ignore ``sim_time``: the world is already at that instant when the
runner calls a node hook, so they read its present state.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from handbus.protocol.tactile_layout import TAXEL_COUNT

WRENCH_SHAPE = (6,)
PRESSURE_SHAPE = (TAXEL_COUNT,)


class WrenchSource(Protocol):
    def __call__(self, sim_time: float) -> np.ndarray: ...


class PressureSource(Protocol):
    def __call__(self, sim_time: float) -> np.ndarray: ...


def _checked(value, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    return arr


# -- wrench ---------------------------------------------------------------------------------
class WorldWrench:
    """True load on the F/T sensor at ``site`` of the MuJoCo world (``World.ft_wrench``)."""

    def __init__(self, world, site: str):
        if not callable(getattr(world, "ft_wrench", None)):
            raise TypeError(f"WorldWrench needs a world with ft_wrench(site); got {type(world).__name__}")
        self.world = world
        self.site = site

    def __call__(self, sim_time: float) -> np.ndarray:
        return _checked(self.world.ft_wrench(self.site), WRENCH_SHAPE, f"world wrench at site {self.site!r}")


class ConstantWrench:
    """A fixed wrench; assign ``.wrench`` to change the load between hook calls."""

    def __init__(self, wrench=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)):
        self.wrench = wrench

    @property
    def wrench(self) -> np.ndarray:
        return self._wrench

    @wrench.setter
    def wrench(self, value) -> None:
        self._wrench = _checked(value, WRENCH_SHAPE, "ConstantWrench wrench")

    def __call__(self, sim_time: float) -> np.ndarray:
        return self._wrench


class FunctionWrench:
    """Wrench as a function of simulated time, e.g. a ramp: ``FunctionWrench(lambda t: ...)``."""

    def __init__(self, function: Callable[[float], object]):
        self.function = function

    def __call__(self, sim_time: float) -> np.ndarray:
        return _checked(self.function(sim_time), WRENCH_SHAPE, "FunctionWrench result")


# -- pressure -------------------------------------------------------------------------------
class WorldPressure:
    """Taxel pressures of the tactile pad ``pad`` of the MuJoCo world (``World.tactile_pressure``)."""

    def __init__(self, world, pad: str):
        if not callable(getattr(world, "tactile_pressure", None)):
            raise TypeError(f"WorldPressure needs a world with tactile_pressure(pad); got {type(world).__name__}")
        self.world = world
        self.pad = pad

    def __call__(self, sim_time: float) -> np.ndarray:
        return _checked(self.world.tactile_pressure(self.pad), PRESSURE_SHAPE, f"world pressure of pad {self.pad!r}")


class ConstantPressure:
    """A fixed pressure image (a scalar fills every taxel); assign ``.pressure`` to change it."""

    def __init__(self, pressure=0.0):
        self.pressure = pressure

    @property
    def pressure(self) -> np.ndarray:
        return self._pressure

    @pressure.setter
    def pressure(self, value) -> None:
        arr = np.asarray(value, dtype=float)
        if arr.ndim == 0:
            arr = np.full(PRESSURE_SHAPE, float(arr))
        self._pressure = _checked(arr, PRESSURE_SHAPE, "ConstantPressure pressure")

    def __call__(self, sim_time: float) -> np.ndarray:
        return self._pressure


class FunctionPressure:
    """Pressure image as a function of simulated time."""

    def __init__(self, function: Callable[[float], object]):
        self.function = function

    def __call__(self, sim_time: float) -> np.ndarray:
        return _checked(self.function(sim_time), PRESSURE_SHAPE, "FunctionPressure result")


# -- when a sensor samples ------------------------------------------------------------------
#: Sim-time slack when deciding whether an instant was reached: physics time is a float sum
#: of substeps, so t = 0.001 * k arrives as 0.000999999... and must still count as reached.
TIME_TOLERANCE_S = 1e-9


class SampleClock:
    """A sensor's sampling instants ``k / rate_hz`` on the simulated-time axis.

    Instants are computed from their integer index, never by accumulating periods, so the
    grid does not drift however long the run (1/38.8 s has no exact binary value). A
    stream started at time ``t`` yields the instants strictly after ``t``: a stream running
    over ``(t, t + 1 s]`` yields exactly ``rate_hz`` samples, and starting one never
    produces a burst of past samples.
    """

    def __init__(self, rate_hz: float):
        self._next_index: int | None = None
        self.rate_hz = rate_hz

    @property
    def rate_hz(self) -> float:
        return self._rate_hz

    @rate_hz.setter
    def rate_hz(self, value: float) -> None:
        if not value > 0:
            raise ValueError(f"sample rate must be positive, got {value!r} Hz")
        self._rate_hz = float(value)
        self._next_index = None  # a new grid: the owner starts it again

    @property
    def running(self) -> bool:
        return self._next_index is not None

    def start(self, sim_time: float) -> None:
        """Anchor the clock: the first instant reported is the first one after ``sim_time``."""
        self._next_index = self._last_reached(sim_time) + 1

    def stop(self) -> None:
        self._next_index = None

    def due(self, sim_time: float) -> list[float]:
        """Sample instants reached since the previous call, up to and including ``sim_time``."""
        last = self._last_reached(sim_time)
        if self._next_index is None or last < self._next_index - 1:
            # Not started, or the world was reset to an earlier time: restart from here.
            self._next_index = last + 1
            return []
        instants = [k / self._rate_hz for k in range(self._next_index, last + 1)]
        self._next_index = last + 1
        return instants

    def _last_reached(self, sim_time: float) -> int:
        return int(np.floor(sim_time * self._rate_hz + TIME_TOLERANCE_S * self._rate_hz))
