"""The three-finger hand's flat-pad tactile image: the pad's elastic layer, not MuJoCo's
force split between its contact points (handbus.firmware_sim.world.hand_world).

Why it matters: the slip extractor of the third paper (eq. 13) differences the image's
centre of pressure at Table II's 0.005-0.1 mm per image; MuJoCo's split of a line contact
between its two end points jumps by millimetres with micro-radians of tilt.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from handbus.firmware_sim.world.hand_world import HandWorld, tilt_pressure, winkler_indentation
from handbus.firmware_sim.world.tactile_projection import centre_of_pressure
from handbus.protocol.tactile_layout import TAXEL_AREA_M2, TAXEL_XY


@settings(max_examples=60, deadline=None)
@given(gaps=st.lists(st.floats(-1e-3, 5e-3), min_size=1, max_size=86),
       volume=st.floats(1e-6, 0.05))
def test_the_indentation_compresses_the_springs_by_the_volume_asked(gaps, volume):
    gaps = np.array(gaps)
    level = winkler_indentation(gaps, volume)
    assert np.clip(level - gaps, 0.0, None).sum() == pytest.approx(volume, rel=1e-9, abs=1e-15)
    assert winkler_indentation(gaps, 2.0 * volume) > level          # more force, deeper


def test_tilting_moves_the_centre_by_the_shift_and_keeps_the_force():
    strip = np.where(np.abs(TAXEL_XY[:, 0]) < 8e-3, 1000.0, 0.0)
    tipped = tilt_pressure(strip, np.array([0.0, 1.5e-3]))
    assert tipped.sum() == pytest.approx(strip.sum(), rel=1e-12)
    np.testing.assert_allclose(centre_of_pressure(tipped), centre_of_pressure(strip) + [0.0, 1.5e-3], atol=1e-9)
    assert tipped.min() >= 0.0 and np.all(tipped[strip == 0.0] == 0.0)   # no load where nothing touches
    far = tilt_pressure(strip, np.array([0.0, 0.05]))                     # more than the strip allows
    assert far.min() >= 0.0 and far.sum() == pytest.approx(strip.sum(), rel=1e-12)
    assert 0.0 < centre_of_pressure(far)[1] < 0.0135


def _cylinder_on_the_thumb(world: HandWorld, tilt: float) -> None:
    """The cylinder 0.2 mm into the thumb's flat pad, its axis along the pad's y, turned by
    ``tilt`` (rad) about the pad's x."""
    origin, axes = world.pad_frame("thumb")
    radius = float(world.model.geom("object").size[0])
    centre = origin + (radius - 0.2e-3) * axes[:, 2]
    # body z (the cylinder's axis) onto the pad's y turned about the pad's x
    axis = math.cos(tilt) * axes[:, 1] + math.sin(tilt) * axes[:, 2]
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, axis)
    world.place_object(centre, quat)
    world.step(1)


def test_a_cylinder_on_the_flat_pad_reads_its_force_and_a_centre_that_moves_smoothly_with_tilt():
    world = HandWorld.packaged(physics_dt=0.0005)
    layer_cops, contact_cops = [], []
    for tilt in np.linspace(-2e-3, 2e-3, 21):
        _cylinder_on_the_thumb(world, tilt)
        xy, fn, _ = world.pad_contacts("thumb")
        total = fn.sum()
        assert total > 0.0
        image = world.tactile_pressure("thumb")
        assert image.sum() * TAXEL_AREA_M2 == pytest.approx(total, rel=1e-9)
        assert np.count_nonzero(image) >= 18            # a strip over the rows, not two points
        layer_cops.append(centre_of_pressure(image)[1])
        contact_cops.append(float(fn @ xy[:, 1] / total))
    layer_steps, contact_steps = np.abs(np.diff(layer_cops)), np.abs(np.diff(contact_cops))
    # MuJoCo's split swings the contact centre across the pad over these 4 mrad ...
    assert np.ptp(contact_cops) > 10e-3
    # ... the layer's image moves by a fraction of a millimetre, in steps 20 times smaller
    assert np.ptp(layer_cops) < 1e-3
    assert layer_steps.max() < 0.05 * contact_steps.max()
