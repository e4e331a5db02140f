"""The API's message schemas (api/schema.py) and the daemon's state machine, in-process:
the hand-written validator agrees with the jsonschema package on the same schemas, every
command has one, and the states allow what docs/mqtt_api.md says."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.daemon.api import schema
from handbus.daemon.api.topics import COMMANDS
from handbus.daemon.state_machine import RigState, StateError, StateMachine



def _jsonschema():
    """The reference implementation, where installed (handbus does not depend on it)."""
    return pytest.importorskip("jsonschema")

ALL_SCHEMAS = {**{f"cmd/{k}": v for k, v in schema.COMMAND_PARAMS.items()},
               "reply": schema.REPLY, "status": schema.STATUS, "telemetry": schema.TELEMETRY, "event": schema.EVENT}

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10, 10) | st.floats(-5, 5, allow_nan=False) | st.text(max_size=5)
    | st.sampled_from(["gripper", "table", "ok", "ready", "force_servo"]),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(
        st.sampled_from(["axis", "velocity", "hold_s", "to", "by", "device", "name", "force", "samples", "ok",
                         "result", "error", "code", "message", "seq", "t", "api", "rig", "state", "x"]),
        children, max_size=4),
    max_leaves=8)


@pytest.mark.parametrize("name", sorted(ALL_SCHEMAS))
def test_every_schema_is_valid_json_schema(name):
    _jsonschema().Draft202012Validator.check_schema(ALL_SCHEMAS[name])


@settings(max_examples=300, deadline=None, derandomize=True)
@given(name=st.sampled_from(sorted(ALL_SCHEMAS)), value=json_values)
def test_the_validator_agrees_with_jsonschema(name, value):
    jsonschema = _jsonschema()
    ours = True
    try:
        schema.validate(value, ALL_SCHEMAS[name])
    except schema.SchemaError:
        ours = False
    assert ours == jsonschema.Draft202012Validator(ALL_SCHEMAS[name]).is_valid(value), (name, value)


def test_every_command_has_a_schema_and_errors_name_the_field():
    assert set(schema.COMMAND_PARAMS) == set(COMMANDS)
    with pytest.raises(schema.SchemaError, match="hold_s.*maximum 2.0"):
        schema.check_params("jog", {"axis": "gripper", "velocity": 1.0, "hold_s": 3.0})
    with pytest.raises(schema.SchemaError, match="unknown parameter 'speeed'"):
        schema.check_params("jog", {"axis": "gripper", "speeed": 1.0})
    with pytest.raises(schema.SchemaError, match="missing required parameter 'axis'"):
        schema.check_params("jog", {"velocity": 1.0})
    schema.check_params("jog", {"axis": "table", "by": -0.01})


def test_motion_needs_armed_estop_always_and_faults_need_a_reset():
    sm = StateMachine()
    with pytest.raises(StateError) as refused:
        sm.require_motion("jog")
    assert refused.value.code == "not_armed"
    sm.estop("early")                                   # accepted even while offline
    assert sm.state == RigState.ESTOP
    sm.reset([])
    sm.arm()
    sm.activity(True, "jog")
    assert sm.state == RigState.RUNNING
    sm.require_motion("jog")
    sm.fault("gripper: heartbeat lost")
    assert sm.state == RigState.FAULT
    with pytest.raises(StateError) as refused:
        sm.require_motion("jog")
    assert "reset" in refused.value.message
    with pytest.raises(StateError) as still:
        sm.reset(["gripper: heartbeat still lost"])
    assert still.value.code == "device_fault" and sm.state == RigState.FAULT
    with pytest.raises(StateError):
        sm.arm()                                        # no arming out of a fault
    sm.reset([])
    assert sm.state == RigState.READY


# -- the F/T calibration commands (arrays of six) -----------------------------------------
six_ish = st.lists(st.integers(-2, 70000) | st.floats(-100, 100, allow_nan=False) | st.none() | st.booleans(),
                   min_size=0, max_size=8)
ft_requests = st.fixed_dictionaries(
    {"device": st.sampled_from(["ft_left", ""])},
    optional={"registers": six_ish | st.text(max_size=3), "wrench": six_ish | st.none(),
              "samples": st.integers(-1, 600), "discard": st.integers(-1, 600), "calibration": st.text(max_size=3)})


@settings(max_examples=300, deadline=None, derandomize=True)
@given(name=st.sampled_from(["ft_info", "ft_capture", "ft_gains", "ft_calibration", "sim_load"]), value=ft_requests)
def test_the_validator_agrees_with_jsonschema_on_the_ft_commands(name, value):
    jsonschema = _jsonschema()
    ours = True
    try:
        schema.check_params(name, value)
    except schema.SchemaError:
        ours = False
    assert ours == jsonschema.Draft202012Validator(schema.COMMAND_PARAMS[name]).is_valid(value), (name, value)


def test_ft_command_errors_name_the_item_and_the_limit():
    schema.check_params("ft_gains", {"device": "ft_left", "registers": [84, 83, 84, 168, 169, 167]})
    schema.check_params("sim_load", {"device": "ft_left", "wrench": [0, 0, 20.5, 0, 0, 0.01]})
    schema.check_params("sim_load", {"device": "ft_left", "wrench": None})
    with pytest.raises(schema.SchemaError, match=r"'registers\[2\]' = 0 is below the minimum 1"):
        schema.check_params("ft_gains", {"device": "ft_left", "registers": [84, 83, 0, 168, 169, 167]})
    with pytest.raises(schema.SchemaError, match=r"'registers' needs at least 6 item\(s\), got 5"):
        schema.check_params("ft_gains", {"device": "ft_left", "registers": [84] * 5})
    with pytest.raises(schema.SchemaError, match=r"'wrench' takes at most 6 item\(s\), got 7"):
        schema.check_params("sim_load", {"device": "ft_left", "wrench": [0] * 7})
    with pytest.raises(schema.SchemaError, match=r"'wrench\[0\]' must be number"):
        schema.check_params("sim_load", {"device": "ft_left", "wrench": ["1", 0, 0, 0, 0, 0]})
    with pytest.raises(schema.SchemaError, match="'samples' = 501 is above the maximum 500"):
        schema.check_params("ft_capture", {"device": "ft_left", "samples": 501})
    with pytest.raises(schema.SchemaError, match="missing required parameter 'wrench'"):
        schema.check_params("sim_load", {"device": "ft_left"})
    assert "not_sim" in schema.ERROR_CODES
