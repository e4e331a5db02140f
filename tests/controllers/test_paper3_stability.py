"""Third paper, eqs. 2-12: the discrete-pole check agrees with the laws run on a 1-axis
fingertip, passes the paper's gains where they work and refuses them where they do not."""

import numpy as np
import pytest

from handbus.controllers.laws.paper3_disturbance_observer import RobustAccelerationController
from handbus.controllers.laws.paper3_kinematics import FingerKinematics
from handbus.controllers.laws.paper3_modes import PAPER_K_PF_UNIT, ForcePositionModes, Mode
from handbus.controllers.laws.paper3_stability import (Paper3UnstableGainsError, check_force_position_modes,
                                               fingertip_mass, loop_poles)

KAPPA = 1500.0 * PAPER_K_PF_UNIT


def simulate(mode, *, mass, period, stiffness, damping=0.0, steps, delay=1):
    """The real law objects on m x'' = u - k x - c x' (exact ZOH over each period), started
    off equilibrium; returns |x| per tick."""
    law = ForcePositionModes(1, modes=mode, crossfade_time=period)
    dob = RobustAccelerationController([mass], 140.0, command_delay=delay)
    law.reset([0.0], [0.0], [0.0])
    dob.reset([0.0])
    # exact ZOH of the spring-mass-damper (same as the check, independently written)
    if stiffness:
        a = np.array([[0.0, 1.0], [-stiffness / mass, -damping / mass]])
        w, v = np.linalg.eig(a)
        phi = (v @ np.diag(np.exp(w * period)) @ np.linalg.inv(v)).real
        gamma = np.linalg.solve(a, phi - np.eye(2)) @ np.array([0.0, 1.0 / mass])
    else:   # free mass: a double integrator (its matrix has no eigenbasis)
        phi = np.array([[1.0, period], [0.0, 1.0]])
        gamma = np.array([period ** 2 / (2 * mass), period / mass])
    x, pending = np.array([1e-4, 0.0]), [0.0] * delay
    out = []
    for _ in range(steps):
        force = stiffness * x[0] + damping * x[1]
        f_ref = law.update([x[0]], [x[1]], [force], period, position_cmd=[0.0], force_cmd=[0.0])
        u = dob.update([x[1]], f_ref / mass, period)[0]
        pending.append(u)
        x = phi @ x + gamma * pending.pop(0)
        out.append(abs(x[0]))
    return np.array(out)


@pytest.mark.parametrize("mode, stiffness", [(Mode.POSITION, 0.0), (Mode.POSITION, 1e4), (Mode.FORCE, 1e4)])
def test_predicted_decay_rate_matches_the_laws_in_simulation(mode, stiffness):
    period, mass = 0.5e-3, 0.1
    case = loop_poles(mass=mass, nominal_mass=mass, g_dis=140.0, period=period, kappa=KAPPA,
                      k_pp=50.0, k_vp=30.0, mode="position" if mode == Mode.POSITION else "force",
                      env_stiffness=stiffness)
    radius = case.spectral_radius
    x = simulate(mode, mass=mass, period=period, stiffness=stiffness, steps=3000)
    # the envelope of |x| shrinks by the spectral radius per tick, late in the transient
    late = x[1000:3000]
    envelope = [late[i:i + 200].max() for i in (0, 1800)]
    measured = (envelope[1] / envelope[0]) ** (1 / 1800)
    assert measured == pytest.approx(radius, abs=2e-4)


def test_predicted_instability_diverges_in_simulation():
    # 1 ms loop on a 1e5 N/m contact without damping: refused, and indeed it blows up
    with pytest.raises(Paper3UnstableGainsError, match="position mode, contact 100000 N/m"):
        check_force_position_modes(mass=0.1, g_dis=140.0, period=1e-3, env_stiffness=1e5)
    x = simulate(Mode.POSITION, mass=0.1, period=1e-3, stiffness=1e5, steps=2000)
    assert x[-1] > 100 * x[0]


def test_paper_gains_pass_at_the_papers_period_and_slower_on_softer_contacts():
    cases = check_force_position_modes(mass=0.1, g_dis=140.0, period=0.25e-3,
                                       env_stiffness=(1e3, 1e4, 5e4))
    assert len(cases) == 7 and all(c.spectral_radius < 1 for c in cases)
    # the force mode's slowest real pole against a stiff contact is the paper's 30 ms
    force_stiff = [c for c in cases if c.mode == "force" and c.env_stiffness == 5e4][0]
    real = force_stiff.poles[np.abs(force_stiff.poles.imag) < 1e-12].real
    rate = -np.log(real.max()) / 0.25e-3
    assert 1 / rate == pytest.approx(0.030, rel=0.1)
    # 4 ms (250 Hz) holds a soft pad, with its damping
    check_force_position_modes(mass=0.1, g_dis=140.0, period=4e-3, env_stiffness=(1e3, 3e3),
                               env_damping=5.0)


def test_k_pf_read_as_plain_newtons_per_newton_is_refused():
    with pytest.raises(Paper3UnstableGainsError, match="K_PF 1500"):
        check_force_position_modes(mass=0.1, g_dis=140.0, period=0.25e-3, env_stiffness=1e3,
                                   k_pf_unit=1.0)


def test_margin_tightens_the_check():
    kwargs = dict(mass=0.1, g_dis=140.0, period=0.25e-3, env_stiffness=1e4)
    radius = max(c.spectral_radius for c in check_force_position_modes(**kwargs))
    with pytest.raises(Paper3UnstableGainsError):
        check_force_position_modes(margin=1.0 - radius + 1e-6, **kwargs)


def test_fingertip_mass_of_a_one_link_lever():
    # straight finger, pushing along z: only the flexion joints move the tip that way;
    # mobility = sum r_j^2 / I_j with levers 0.162, 0.097, 0.042 m
    kin = FingerKinematics()
    inertia = np.array([1e-4, 2e-4, 1e-4, 5e-5])
    m = fingertip_mass(kin.jacobian(np.zeros(4)), inertia, [0, 0, 1])
    assert m == pytest.approx(1.0 / (0.162 ** 2 / 2e-4 + 0.097 ** 2 / 1e-4 + 0.042 ** 2 / 5e-5))
    with pytest.raises(ValueError, match="singular"):
        fingertip_mass(kin.jacobian(np.zeros(4)), inertia, [1, 0, 0])


@pytest.mark.parametrize("kwargs, name", [
    (dict(g_dis=0.0), "g_dis"), (dict(period=-1e-3), "period"), (dict(mass=float("nan")), "mass"),
    (dict(k_pp=-1.0), "k_pp"), (dict(k_pf=0.0), "k_pf"), (dict(env_stiffness=-1.0), "env_stiffness"),
    (dict(delay_samples=-1), "delay_samples"), (dict(margin=1.0), "margin"),
])
def test_bad_parameters_are_named(kwargs, name):
    args = dict(mass=0.1, g_dis=140.0, period=0.25e-3, env_stiffness=1e3)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        check_force_position_modes(**args)
