"""The tactile projection (contacts -> 86 taxel pressures) on its own, and a threaded reader."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from handbus.firmware_sim.world import World, centre_of_pressure, pressure_from_contacts
from handbus.protocol.tactile_layout import PAD_HEIGHT_M, PAD_WIDTH_M, PITCH_M, TAXEL_AREA_M2, TAXEL_XY


def test_empty_and_non_compressive_contacts_give_a_blank_image():
    assert not pressure_from_contacts(np.zeros((0, 2)), np.zeros(0)).any()
    assert not pressure_from_contacts([[0.0, 0.0]], [-1.0]).any()


def test_random_patches_conserve_force_and_centre_of_pressure():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(1, 7))
        centre = rng.uniform([-0.008, -0.007], [0.008, 0.007])
        xy = centre + rng.uniform(-0.006, 0.006, size=(n, 2))
        f = rng.uniform(0.1, 3.0, size=n)
        p = pressure_from_contacts(xy, f)
        assert p.shape == (86,) and np.all(p >= 0.0)
        assert p.sum() * TAXEL_AREA_M2 == pytest.approx(f.sum(), rel=1e-9)
        cop = f @ xy / f.sum()
        # exact for point, line and regular patches; skinny triangles: within 0.5 mm
        assert np.linalg.norm(centre_of_pressure(p) - cop) < 0.2 * PITCH_M


def test_face_contact_is_uniform_and_point_contact_is_local():
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [PAD_WIDTH_M / 2, PAD_HEIGHT_M / 2]
    p = pressure_from_contacts(corners, np.full(4, 2.5))
    np.testing.assert_allclose(p, 10.0 / (86 * TAXEL_AREA_M2))
    # a point between four taxel centres spreads over exactly those four, centre kept
    p = pressure_from_contacts([[0.0, 0.5 * PITCH_M]], [1.0])
    assert np.count_nonzero(p) == 4
    np.testing.assert_allclose(centre_of_pressure(p), [0.0, 0.5 * PITCH_M], atol=1e-12)
    p = pressure_from_contacts([[0.0011, -0.0023]], [2.0])
    np.testing.assert_allclose(centre_of_pressure(p), [0.0011, -0.0023], atol=1e-12)
    # a line contact (cylinder on the pad): one column pair, uniform along the line
    p = pressure_from_contacts([[0.0, -PAD_HEIGHT_M / 2], [0.0, PAD_HEIGHT_M / 2]], [1.0, 1.0])
    on_line = np.abs(TAXEL_XY[:, 0]) < PITCH_M
    assert np.all(p[~on_line] == 0.0) and np.all(p[on_line] > 0.0)
    np.testing.assert_allclose(centre_of_pressure(p), [0.0, 0.0], atol=1e-12)
    # a point on the removed corner of the array still lands on the nearest taxel
    p = pressure_from_contacts([[PAD_WIDTH_M / 2, PAD_HEIGHT_M / 2]], [1.0])
    assert p.sum() * TAXEL_AREA_M2 == pytest.approx(1.0)


def test_reading_from_another_thread_while_stepping():
    w = World.reference()
    g = w.grasp_geometry()
    w.set_motor_angle(g.motor_angle_at_contact)
    w.set_joint_torque("motor", g.torque_for_grasp_force(5.0))
    errors = []
    done = threading.Event()

    def reader():
        while not done.is_set():
            with w.lock:  # a consistent snapshot of one substep
                p = w.tactile_pressure("pad_left")
                n = w.contact_normal_force("left")
            if abs(p.sum() * TAXEL_AREA_M2 - n) > 1e-9 * max(n, 1.0):
                errors.append((p.sum() * TAXEL_AREA_M2, n))

    t = threading.Thread(target=reader)
    t.start()
    try:
        w.advance(0.2)
    finally:
        done.set()
        t.join()
    assert not errors
    assert w.contact_normal_force("left") == pytest.approx(5.0, rel=0.02)


def test_divergence_raises_physics_error():
    import mujoco

    from handbus.firmware_sim.world import PhysicsError

    w = World.reference()
    w.set_joint_torque("tip_left", 1e30)
    previous = mujoco.get_mju_user_warning()
    warnings = []
    mujoco.set_mju_user_warning(warnings.append)  # keep MuJoCo from writing MUJOCO_LOG.TXT
    try:
        with pytest.raises(PhysicsError, match="diverged"):
            w.advance(0.01)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert any("unstable" in m for m in warnings)


def test_physics_refuses_to_run_inside_an_event_loop_but_runs_in_a_worker_thread():
    import asyncio

    w = World.reference()

    async def main():
        with pytest.raises(RuntimeError, match="asyncio"):
            w.advance(0.001)
        await asyncio.to_thread(w.advance, 0.01)

    asyncio.run(main())
    assert w.substeps == round(0.01 / w.physics_dt)
