"""Unchanged on real hardware: the first paper's controller objects, exactly as the lock-step
experiment runs them, close on and hold the object against `hand-sim` in another process over
udp_multicast, free-running (physics paced to wall time, the loop paced by PacedTicker whose
deadline sends the SYNC). The import-linter contract in pyproject.toml shows the other half:
controllers import no transport and no emulator."""

from __future__ import annotations

import pytest

from handbus.controllers.runtime import BusBudgetError
from handbus.bus.config import free_udp_port
from handbus.handctl.bench.free_running import hand_sim_process, run_free_running_grasp
from handbus.experiments.runner import REFERENCE_RIG

pytestmark = pytest.mark.timeout(240)


async def test_controllers_hold_the_object_over_a_socket_free_running():
    port = free_udp_port()
    with hand_sim_process(REFERENCE_RIG, port, 0.002):
        result = await run_free_running_grasp(500.0, 3.0, port=port)
    assert result.touched, "the fingers never touched the object"
    # eq. 12 at rest: F = f/mu + Fi with f = m g / 2 per finger = 0.981 N -> 3.45 N
    assert result.reference_n == pytest.approx(0.2 * 9.81 / 0.8 + 1.0, abs=1e-3)
    # Free-running on two shared cores: late periods disturb the servo, so a wider band
    # than lock-step's 3 %, still far from a dropped (0 N) or crushed object.
    assert result.grasp_force_n == pytest.approx(result.reference_n, rel=0.15)
    # the object hangs in the grasp: the fingers feel its whole weight (m g = 1.962 N)
    assert result.felt_weight_n == pytest.approx(0.2 * 9.81, rel=0.1)
    assert result.loop["fault_stops"] == 0 and result.loop["controller_errors"] == 0
    assert result.pacing["achieved_hz"] > 0


async def test_a_rate_the_bus_cannot_carry_is_refused_before_anything_moves():
    # No emulator needed: the budget is checked before the rig is opened.
    with pytest.raises(BusBudgetError, match="does not fit the bus"):
        await run_free_running_grasp(1000.0, 1.0, port=free_udp_port())
