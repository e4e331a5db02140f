"""A rig file's [hand] table is checked when the rig file is read (handbus/rig_hand.py):
each mistake is refused naming the table and the key."""

import copy
import tomllib

import pytest

from handbus.errors import ConfigError
from handbus.rig_catalog import packaged_rig
from handbus.rig_file import load_rig, parse_rig

PATH = packaged_rig("three_finger")


@pytest.fixture(scope="module")
def data():
    return tomllib.loads(PATH.read_text())


def _parse(data, change):
    d = copy.deepcopy(data)
    change(d)
    return parse_rig(d, PATH)


def test_the_packaged_hand_reads_and_a_rig_without_one_has_none(data):
    spec = load_rig(PATH)
    assert set(spec.hand.fingers) == {"thumb", "index", "middle"}
    assert spec.hand.fingers["index"].base_rotation.shape == (3, 3)
    assert load_rig(packaged_rig("reference")).hand is None


@pytest.mark.parametrize("change, message", [
    (lambda d: d["hand"].pop("joint_inertia"), r"\[hand.joint_inertia\]"),
    (lambda d: d["hand"]["joint_inertia"].pop("index_flex2"), "has no index_flex2"),
    (lambda d: d["hand"]["joint_inertia"].update(pinky_abd=0.001), "no servo_amp node of that name"),
    (lambda d: d["hand"]["joint_inertia"].update(thumb_abd=-1.0), "thumb_abd must be a positive number"),
    (lambda d: d["hand"]["fingers"].pop("thumb"), "a thumb among them"),
    (lambda d: d["hand"]["fingers"]["index"].pop("tip_p_sensor"), "needs tip_p_sensor"),
    (lambda d: d["hand"]["fingers"]["index"].update(link_lengths=[0.06, 0.05]), "link_lengths: give 3 numbers"),
    (lambda d: d["hand"]["fingers"]["index"].update(link_lengths=[0.06, 0.0, 0.04]), "must be positive"),
    (lambda d: d["hand"]["fingers"]["index"].update(base_rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
     "is not a rotation"),
    (lambda d: d["hand"]["fingers"]["index"].update(pad_stifness=1.0), "pad_stiffness"),
    (lambda d: d["hand"]["fingers"]["index"].update(pad_damping=-5.0), r"pad_damping must be a positive number \(N s/m\)"),
    (lambda d: d["hand"].update(palm="here"), "palm: give 3 numbers"),
    (lambda d: d["hand"].update(fingerz={}), "fingers"),
])
def test_each_mistake_is_refused_naming_it(data, change, message):
    with pytest.raises(ConfigError, match=message):
        _parse(data, change)
