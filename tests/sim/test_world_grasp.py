"""Grasp physics of the reference rig: F/T convention, tactile images, grasp force at the
rated torque, finger stiffness Kx, drive coupling, Coulomb threshold, creep and the
effective friction coefficient at slip onset (first paper, eqs. 7-10; second paper, Kx)."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.firmware_sim.world import World, centre_of_pressure
from handbus.protocol.tactile_layout import TAXEL_AREA_M2

G = 9.81


def close_on_object(w: World, force: float, settle: float = 0.3) -> None:
    """Fingers at contact, then a constant motor torque for ``force`` N per finger."""
    g = w.grasp_geometry()
    w.set_motor_angle(g.motor_angle_at_contact)
    w.set_joint_torque("motor", g.torque_for_grasp_force(force))
    w.advance(settle)


def drop_table(w: World, accel: float, depth: float = 0.02) -> float:
    """Move the table down by ``depth`` with constant acceleration ``accel`` (a pre-step hook
    commands the trajectory every substep, as the table firmware does); returns the time."""
    t0, z0 = w.time, w.table_position()
    T = float(np.sqrt(2.0 * depth / accel))

    def trajectory(world: World, dt: float) -> None:
        t = min(world.time + dt - t0, T)
        moving = t < T
        world.set_table_target(z0 - 0.5 * accel * t * t, -accel * t if moving else 0.0)

    w.add_pre_step(trajectory)
    try:
        w.advance(T)
    finally:
        w.remove_pre_step(trajectory)
    w.set_table_target(z0 - depth)
    return T


@pytest.fixture(scope="module")
def held():
    """The default object (0.2 kg, mu 0.4) squeezed with 4 N per finger, table dropped away."""
    w = World.reference()
    close_on_object(w, 4.0)
    drop_table(w, 2.0)
    w.advance(0.2)
    return w


def test_ft_convention_squeeze_and_weight(held):
    w = held
    m = w.object_mass
    fl, fr = w.ft_wrench("ft_left"), w.ft_wrench("ft_right")
    # squeezing reads Fz > 0, the same on both sides, equal to the motor's static force
    assert fl[2] > 0 and fr[2] > 0
    assert fl[2] == pytest.approx(fr[2], rel=1e-3)
    assert fl[2] == pytest.approx(4.0, rel=0.01)
    assert fl[2] == pytest.approx(w.contact_normal_force("left"), rel=1e-3)
    # the weight, felt as friction, reads Fx > 0 (down), m g / 2 on each finger
    assert fl[0] == pytest.approx(m * G / 2, rel=0.02)
    assert fr[0] == pytest.approx(m * G / 2, rel=0.02)
    assert abs(fl[1]) < 0.01 and abs(fr[1]) < 0.01
    # the object is no longer on the table: the fingers carry all of it
    assert w.table_position() < -0.019
    # raw readings add the static weight of the 5 g fingertip below the sensor
    raw = w.ft_wrench("ft_left", raw=True)
    tip = w.grasp_geometry().fingertip_mass
    assert raw[0] - fl[0] == pytest.approx(tip * G, rel=1e-3)
    np.testing.assert_allclose(raw[1:3], fl[1:3], atol=1e-9)


def test_tactile_image_carries_the_contact_force(held):
    w = held
    for pad in ("pad_left", "pad_right"):
        p = w.tactile_pressure(pad)
        assert p.shape == (86,) and np.all(p >= 0.0)
        total = p.sum() * TAXEL_AREA_M2
        assert total == pytest.approx(w.contact_normal_force(pad), rel=0.02)
        # the object's face covers the whole pad: pressure everywhere, centre of pressure central
        assert np.count_nonzero(p) == 86
        np.testing.assert_allclose(centre_of_pressure(p), [0.0, 0.0], atol=0.5e-3)


def test_centre_of_pressure_follows_the_contact_patch():
    # a 40 mm tall object, shifted 20 mm sideways: it covers the lower half of the pads and
    # 20 of their 30 mm width, so the contact patch centre is at x = +-5 mm, y = -6.75 mm
    w = World.reference(object_size=(0.05, 0.05, 0.04))
    w.place_object((0.0, 0.02, 0.02))
    close_on_object(w, 4.0)
    for side, x in (("left", 5e-3), ("right", -5e-3)):
        p = w.tactile_pressure(f"pad_{side}")
        assert p.sum() * TAXEL_AREA_M2 == pytest.approx(w.contact_normal_force(side), rel=0.02)
        cop = centre_of_pressure(p)
        np.testing.assert_allclose(cop, [x, -6.75e-3], atol=1.5e-3)
        xy, fn, _ = w.pad_contacts(side)
        np.testing.assert_allclose(cop, fn @ xy / fn.sum(), atol=0.3e-3)
        # no pressure on the taxel rows above the object's top edge (y > 1.5 mm)
        from handbus.protocol.tactile_layout import TAXEL_XY

        assert np.all(p[TAXEL_XY[:, 1] > 1.6e-3] == 0.0)


def test_rated_torque_gives_20_N_and_Kx_is_80_N_per_rad():
    w = World.reference()
    g = w.grasp_geometry()
    close_on_object(w, 5.0)
    drop_table(w, 2.0)
    w.advance(0.3)
    theta5 = w.joint_position("motor")
    f5 = w.contact_normal_force("left")
    w.set_joint_torque("motor", g.rated_torque)
    w.advance(0.6)
    f20 = 0.5 * (w.contact_normal_force("left") + w.contact_normal_force("right"))
    assert f20 == pytest.approx(g.rated_grasp_force, rel=0.01)
    assert f20 == pytest.approx(20.0, rel=0.01)
    assert w.ft_wrench("ft_right")[2] == pytest.approx(20.0, rel=0.01)
    kx = (f20 - f5) / (w.joint_position("motor") - theta5)
    assert kx == pytest.approx(g.Kx, rel=0.03)
    # the rack-and-pinion coupling holds: finger = k2 * motor within 0.1 % of the spring travel
    err = w.joint_position("finger_left") - g.k2 * w.joint_position("motor")
    assert abs(err) < 1e-3 * abs(w.joint_position("tip_left"))


@pytest.mark.parametrize("accel", [0.3, 2.0])
@pytest.mark.parametrize("factor, holds", [(0.9, False), (1.3, True)])
def test_coulomb_threshold_when_the_table_drops_away(accel, factor, holds):
    w = World.reference()
    F = factor * w.min_grasp_force()
    close_on_object(w, F)
    w.mark_slip_reference()
    drop_table(w, accel)
    w.advance(0.2)
    slip = -w.object_slip("left")[1]  # downward slip of the object through the fingers
    if holds:
        assert slip < 0.2e-3  # only the elastic shear of the pads (about 50 um)
        assert w.table_position() - (w.object_position()[2] - 0.04) < -0.019  # the table left it
    else:
        assert slip > 10e-3


@pytest.mark.parametrize("mass, mu", [(0.2, 0.4), (0.35, 0.5)])
def test_creep_of_a_held_object_is_below_0_05_mm_per_s(mass, mu):
    w = World.reference(object_mass=mass, object_friction=mu)
    close_on_object(w, 1.5 * w.min_grasp_force())
    drop_table(w, 2.0)
    w.advance(0.3)
    w.mark_slip_reference()
    w.advance(5.0)
    creep = np.linalg.norm(w.object_slip("left")) / 5.0
    assert creep < 0.05e-3
    assert np.linalg.norm(w.object_slip("right")) / 5.0 < 0.05e-3


@pytest.mark.parametrize("mass, mu", [(0.2, 0.4), (0.35, 0.5), (0.3, 0.47)])
def test_effective_friction_at_slip_onset_is_mu(mass, mu):
    w = World.reference(object_mass=mass, object_friction=mu)
    g = w.grasp_geometry()
    fmin = w.min_grasp_force()
    close_on_object(w, 1.1 * fmin)
    drop_table(w, 2.0)
    w.advance(0.2)
    # lower the grasp force slowly (0.4 fmin/s) until the object slips (> 1 mm/s)
    n = round(0.5 / w.physics_dt)
    before = None
    prev = w.object_slip("left")[1]
    for k in range(n):
        w.set_joint_torque("motor", g.torque_for_grasp_force((1.1 - 0.2 * k / n) * fmin))
        w.step(1)
        s = w.object_slip("left")[1]
        if (prev - s) / w.physics_dt > 1e-3:
            break
        prev = s
        ft = w.ft_wrench("ft_left")
        before = ft[0] / ft[2]  # f / F of the left finger
    else:
        pytest.fail("the object never slipped")
    assert before == pytest.approx(mu, rel=0.05)
    assert before == pytest.approx(mu, rel=0.005)  # measured: 0.02 %


def test_slip_follows_coulomb_sliding_without_chatter():
    # at 0.8 of the minimum force the object slides at g (1 - 0.8) with a steady grasp force
    w = World.reference()
    g = w.grasp_geometry()
    fmin = w.min_grasp_force()
    close_on_object(w, 1.5 * fmin)
    drop_table(w, 2.0, depth=0.1)
    w.set_joint_torque("motor", g.torque_for_grasp_force(1.02 * fmin))
    w.advance(0.2)
    w.set_joint_torque("motor", g.torque_for_grasp_force(0.8 * fmin))
    w.advance(0.12)  # let the motor settle on the new torque
    normal, v = [], []
    for _ in range(200):
        w.step(1)
        normal.append(w.contact_normal_force("left"))
        v.append(w.object_velocity()[2])
    normal = np.asarray(normal)
    assert normal.min() > 0.95 * normal.mean()
    assert normal.mean() == pytest.approx(0.8 * fmin, rel=0.01)
    accel = (v[-1] - v[0]) / (199 * w.physics_dt)
    assert accel == pytest.approx(-G * 0.2, rel=0.03)
    ft = w.ft_wrench("ft_left")
    assert ft[0] / ft[2] == pytest.approx(w.object_friction, rel=1e-3)
