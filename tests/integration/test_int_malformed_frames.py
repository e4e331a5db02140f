"""Frames no driver would send, put on the wire by a third python-can bus INTO the running
emulated rig and the running host Rig: nothing crashes, everything keeps working, and every
bad frame is counted where an operator can see it. Plus a node missing from the bus."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.devices.rig import RigError
from handbus.protocol.cia402 import Command, Mode, PowerState
from handbus.protocol.cob_id import NMT_ID, SYNC_ID, Function, cob_id
from handbus.protocol.emcy import EmcyCode
from handbus.protocol.nmt import NmtState
from handbus.protocol.pdo import encode_rpdo1
from int_fixtures import frame, reference_spec, running_rig, wait_until, without_node

DRIVES = ("gripper", "table")
SENSORS = ("ft_left", "ft_right", "tactile_left", "tactile_right")

# Ids each side listens to, with the only DLCs the protocol allows there (docs/protocol.md).
NODE_BOUND = {  # (function, DLCs allowed)
    Function.SDO_REQUEST: {8}, Function.RPDO1: {7}, Function.RPDO2: {6},
}
SENSOR_BOUND = {Function.FT_COMMAND: {8}, Function.TACTILE_COMMAND: {8}}
HOST_BOUND = {
    Function.HEARTBEAT: {1}, Function.EMCY: {8}, Function.TPDO1: {7}, Function.TPDO2: {8},
    Function.SDO_RESPONSE: {8}, Function.FT_SAMPLE_A: {8}, Function.FT_SAMPLE_B: {8},
    Function.FT_RESPONSE: {8}, Function.TACTILE_SEGMENT: {8}, Function.TACTILE_RESPONSE: {8},
}


@pytest.fixture
async def r():
    # Host and emulator share this interpreter: a stall while hundreds of bad frames are
    # counted and logged is not a lost host, so the drives' watch on the host's heartbeat
    # (80 ms as filed) is relaxed, as the experiments' runner does. Seen in CI: the drives'
    # EMCY 0x8130 came before the 0x8210 the garbage test waits for.
    async with running_rig(reference_spec().with_comm_timeouts(heartbeat_timeout_s=2.0, watchdog_ms=2000)) as running:
        yield running


def node_ids(r) -> dict[str, int]:
    return {n.name: n.node_id for n in r.rig.spec.nodes}


def snapshot(r) -> dict[str, int]:
    """Every counter a bad frame may land in, emulator side and host side."""
    rig, out = r.rig, {}
    for name in (*DRIVES, *SENSORS):
        node = r.node(name)
        out[f"emu.{name}.malformed"] = node.malformed_frames
    for name in DRIVES:
        node, drv = r.node(name), rig.drivers[name]
        out[f"emu.{name}.rpdo_length_errors"] = node.rpdo_length_errors
        out[f"emu.{name}.sdo_malformed"] = node.sdo.malformed_frames
        out[f"host.{name}.malformed_pdos"] = drv.malformed_pdos
        out[f"host.{name}.emcy_malformed"] = drv.emcy.malformed
        out[f"host.{name}.sdo_unexpected"] = drv.sdo.unexpected_responses
    for name in (*DRIVES, *SENSORS):
        out[f"host.{name}.heartbeat_malformed"] = rig.presence[name].malformed
    for name in SENSORS:
        drv = rig.drivers[name]
        out[f"host.{name}.malformed"] = drv.counters.malformed_frames
        out[f"host.{name}.response_malformed"] = drv._commands.malformed_responses
    out["host.pump.unhandled"] = rig.pump.counters.unhandled
    out["host.pump.error_frames"] = rig.pump.counters.error_frames
    return out


def increments(before: dict[str, int], after: dict[str, int]) -> dict[str, int]:
    return {k: after[k] - before[k] for k in after if after[k] != before[k]}


async def still_works(r, steps: int = 10) -> None:
    """The emulated nodes and the host pump still do their jobs after the bad frames."""
    rig = r.rig
    boards = [rig.ft(name) for name in ("ft_left", "ft_right")]
    before = [b.counters.samples for b in boards]
    await r.steps(steps)
    # each step returned once the cycle's TPDO2s were in, so its F/T samples are in too
    assert [b.counters.samples for b in boards] == [n + steps for n in before], "F/T samples stopped"
    assert r.host.clock.stats.syncs == rig.sync_stats.syncs
    assert all(b.latest_valid is not None for b in boards)
    for drv in (rig.servo(), rig.table()):
        assert await drv.sdo.read(0x1000) == drv.od.get(0x1000).default
    assert r.host.node_errors == 0
    assert rig.pump.counters.callback_errors == 0
    assert rig.missing_nodes() == []


# -- one of each, with the counter it must land in -----------------------------------------
def one_bad_frame_each(ids: dict[str, int]) -> list[tuple[object, dict[str, int]]]:
    g, t, fl, tl = ids["gripper"], ids["table"], ids["ft_left"], ids["tactile_left"]
    every_node = {f"emu.{n}.malformed": 1 for n in (*DRIVES, *SENSORS)}
    return [(msg, {**effect, "host.pump.unhandled": 1}) for msg, effect in [
        # into the emulator
        (frame(cob_id(Function.SDO_REQUEST, g), [0x40, 0x00, 0x10, 0x00]),
         {"emu.gripper.malformed": 1, "emu.gripper.sdo_malformed": 1}),
        (frame(cob_id(Function.SDO_REQUEST, t), b"", is_remote_frame=True), {"emu.table.malformed": 1}),
        (frame(NMT_ID, [0x01]), every_node),                      # NMT start, DLC 1
        (frame(NMT_ID, [0x55, 0x00]), every_node),                # NMT command nobody knows
        (frame(SYNC_ID, [1, 2, 3]), {"emu.gripper.malformed": 1, "emu.table.malformed": 1}),
        (frame(cob_id(Function.FT_COMMAND, fl), [0x06, 0, 0]), {"emu.ft_left.malformed": 1}),
        (frame(cob_id(Function.TACTILE_COMMAND, tl), [0x06]), {"emu.tactile_left.malformed": 1}),
    ]] + [
        # into the host, as if a node had sent them
        (frame(cob_id(Function.HEARTBEAT, g), [0x05, 0x00]), {"host.gripper.heartbeat_malformed": 1}),
        (frame(cob_id(Function.HEARTBEAT, fl), [0x42]), {"host.ft_left.heartbeat_malformed": 1}),  # no such NMT state
        (frame(cob_id(Function.TPDO1, g), [0x37, 0x02]), {"host.gripper.malformed_pdos": 1}),
        (frame(cob_id(Function.TPDO2, t), [0, 0, 0, 0]), {"host.table.malformed_pdos": 1}),
        (frame(cob_id(Function.EMCY, g), [0x10, 0x23, 0x01]), {"host.gripper.emcy_malformed": 1}),
        (frame(cob_id(Function.SDO_RESPONSE, t), [0x60, 0, 0]), {"host.table.sdo_unexpected": 1}),
        (frame(cob_id(Function.FT_SAMPLE_A, fl), [0xFF] * 5), {"host.ft_left.malformed": 1}),
        (frame(cob_id(Function.FT_SAMPLE_B, fl), [0xFF] * 8), {"host.ft_left.malformed": 1}),  # counts > 4095
        (frame(cob_id(Function.FT_RESPONSE, fl), [0x06, 0]), {"host.ft_left.response_malformed": 1}),
        (frame(cob_id(Function.TACTILE_SEGMENT, tl), [0, 20, 0, 0, 0, 0, 0, 0]),  # segment 20 of 15
         {"host.tactile_left.malformed": 1}),
        # nobody's
        (frame(0x7F0, [1]), {"host.pump.unhandled": 1}),          # heartbeat of node 112: not in the rig
        (frame(0x15F, [0] * 8), {"host.pump.unhandled": 1}),      # tactile segment of node 31
        (frame(0x1ABCDEF, [1, 2, 3], is_extended_id=True), {"host.pump.unhandled": 1}),
        (frame(0, b"", is_error_frame=True), {"host.pump.error_frames": 1}),
    ]


def add(total: dict[str, int], more: dict[str, int]) -> None:
    for k, v in more.items():
        total[k] = total.get(k, 0) + v


async def test_each_bad_frame_is_counted_where_it_belongs_and_nothing_breaks(r):
    cases = one_bad_frame_each(node_ids(r))
    for msg, expected in cases:
        before = snapshot(r)
        r.send_raw([msg])
        await wait_until(lambda: all(snapshot(r)[k] - before[k] >= v for k, v in expected.items()), f"{msg} counted")
        # one frame at a time, so a wrong DLC in one place is never taken for a frame elsewhere
        assert increments(before, snapshot(r)) == expected, msg
    # the malformed SYNC did not move the world nor make the nodes answer
    assert r.host.clock.stats.syncs == r.rig.sync_stats.syncs
    await still_works(r)


async def test_random_garbage_at_every_id(r):
    """Seeded garbage at every id either side listens to, always with a DLC the protocol does
    not allow there (a well-formed random frame would be a real command, not garbage), plus
    ids nobody owns. Every frame must show up in exactly the counters predicted for it."""
    rng = np.random.default_rng(20240611)
    ids = node_ids(r)
    targets: list[tuple[int, set[int], dict[str, int]]] = [
        (NMT_ID, {2}, {f"emu.{n}.malformed": 1 for n in (*DRIVES, *SENSORS)}),
        (SYNC_ID, {0, 1}, {f"emu.{n}.malformed": 1 for n in DRIVES}),
    ]
    for name in DRIVES:
        i = ids[name]
        targets += [
            (cob_id(Function.SDO_REQUEST, i), {8}, {f"emu.{name}.malformed": 1, f"emu.{name}.sdo_malformed": 1}),
            (cob_id(Function.RPDO1, i), {7}, {f"emu.{name}.rpdo_length_errors": 1}),
            (cob_id(Function.RPDO2, i), {6}, {f"emu.{name}.rpdo_length_errors": 1}),
            (cob_id(Function.TPDO1, i), {7}, {f"host.{name}.malformed_pdos": 1}),
            (cob_id(Function.TPDO2, i), {8}, {f"host.{name}.malformed_pdos": 1}),
            (cob_id(Function.EMCY, i), {8}, {f"host.{name}.emcy_malformed": 1}),
            (cob_id(Function.SDO_RESPONSE, i), {8}, {f"host.{name}.sdo_unexpected": 1}),
        ]
    for name in SENSORS:
        i = ids[name]
        ft = name.startswith("ft")
        cmd, rsp = (Function.FT_COMMAND, Function.FT_RESPONSE) if ft else (Function.TACTILE_COMMAND, Function.TACTILE_RESPONSE)
        targets += [(cob_id(cmd, i), {8}, {f"emu.{name}.malformed": 1}),
                    (cob_id(rsp, i), {8}, {f"host.{name}.response_malformed": 1})]
        for stream in ((Function.FT_SAMPLE_A, Function.FT_SAMPLE_B) if ft else (Function.TACTILE_SEGMENT,)):
            targets.append((cob_id(stream, i), {8}, {f"host.{name}.malformed": 1}))
    for name, i in ids.items():
        targets.append((cob_id(Function.HEARTBEAT, i), {1}, {f"host.{name}.heartbeat_malformed": 1}))
    used = {t[0] for t in targets} | {cob_id(f, i) for f in Function if f not in (Function.NMT, Function.SYNC)
                                      for i in ids.values()}
    frames, expected = [], {}
    for _ in range(300):
        if rng.random() < 0.15:  # an id no node of this rig uses
            while (arbitration_id := int(rng.integers(0x001, 0x800))) in used:
                pass
            dlc, effect = int(rng.integers(0, 9)), {"host.pump.unhandled": 1}
        else:
            arbitration_id, allowed, effect = targets[int(rng.integers(len(targets)))]
            if not any(k.startswith("host.") for k in effect):  # the host pump owns none of the nodes' ids
                effect = {**effect, "host.pump.unhandled": 1}
            dlc = int(rng.choice([n for n in range(9) if n not in allowed]))
        frames.append(frame(arbitration_id, rng.integers(0, 256, dlc, dtype=np.uint8).tobytes()))
        add(expected, effect)
    assert all(f"emu.{n}.rpdo_length_errors" in expected for n in DRIVES)  # the sample covers the RPDOs

    await r.steps(2)  # the drives' power state is known before the garbage
    before = snapshot(r)
    r.send_raw(frames)
    await wait_until(lambda: all(snapshot(r)[k] - before[k] >= v for k, v in expected.items()), "all garbage counted")
    assert increments(before, snapshot(r)) == expected
    # A PDO with the wrong length is reported by the drive itself (EMCY 0x8210, CiA 301), and
    # the host's drive takes an EMCY as a fault: that is how the operator sees it.
    await wait_until(lambda: all(r.rig.drivers[n].faulted for n in DRIVES), "the drives' EMCY 0x8210")
    for name in DRIVES:
        drv = r.rig.drivers[name]
        assert EmcyCode.PDO_LENGTH in [e.code for _, e in drv.emcy.history], name
        assert drv.faulted and "0x8210" in drv.fault
        await drv.fault_reset()  # the drive itself never left SWITCH_ON_DISABLED: acknowledged at once
        assert not drv.faulted
    await still_works(r)


async def test_wrong_length_rpdo_faults_the_host_drive_and_enable_recovers(r):
    gripper, node = r.rig.servo(), r.node("gripper")
    r.send_raw([frame(cob_id(Function.RPDO1, gripper.node_id), [0x0F, 0x00, 0x09])])
    await wait_until(lambda: gripper.faulted, "gripper fault from EMCY 0x8210")
    assert "EMCY 0x8210" in gripper.fault
    assert node.rpdo_length_errors == 1
    await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)   # a good RPDO clears it on the drive
    assert gripper.fault is None and gripper.power_state == PowerState.OPERATION_ENABLED
    assert gripper.emcy.last.code == EmcyCode.NO_ERROR       # the drive's error reset notice
    gripper.command_velocity(3.0)
    await r.steps(50)
    assert gripper.velocity == pytest.approx(3.0, rel=0.1)


async def test_the_rig_stays_in_lock_step_while_every_drive_is_faulted(r):
    """EMCY-faulted drives still answer SYNC (NMT operational), so a step still waits for
    their TPDO2: the cycle's inputs are in when it returns, and ticking() does not race
    ahead of the emulator with SYNCs nobody has answered yet."""
    rig, board = r.rig, r.rig.ft("ft_left")
    await r.steps(2)
    r.send_raw([frame(cob_id(Function.RPDO1, d.node_id), [0x06]) for d in rig.drives])
    await wait_until(lambda: all(d.faulted for d in rig.drives), "both drives faulted (EMCY 0x8210)")
    samples = board.counters.samples
    await r.steps(10)
    assert board.counters.samples == samples + 10
    for _ in range(5):
        async with rig.ticking():
            await board.tare(10)
        await rig.step()
        assert r.host.clock.stats.syncs == rig.sync_stats.syncs
        assert board.counters.samples - samples == rig.sync_stats.syncs - 2


async def test_impossible_power_state_requests_change_nothing(r):
    """RPDO1s a confused master might send: enable operation straight from switch on
    disabled, an unsupported mode. The drive refuses them, counts them, and the normal
    enable walk still works."""
    gripper, node = r.rig.servo(), r.node("gripper")
    await r.steps(2)
    assert gripper.power_state == PowerState.SWITCH_ON_DISABLED
    rpdo1 = cob_id(Function.RPDO1, gripper.node_id)
    r.send_raw([frame(rpdo1, encode_rpdo1(int(Command.ENABLE_OPERATION), int(Mode.CYCLIC_SYNC_VELOCITY), 1000)),
                frame(rpdo1, encode_rpdo1(int(Command.DISABLE_VOLTAGE), 42, 0))])
    await wait_until(lambda: node.rejected_pdo_values == 1, "mode 42 refused")
    assert node.psm.ignored_requests == 1
    await r.steps(3)
    assert gripper.power_state == PowerState.SWITCH_ON_DISABLED and not gripper.faulted
    await r.rig.enable(gripper, Mode.CYCLIC_SYNC_VELOCITY)
    assert gripper.power_state == PowerState.OPERATION_ENABLED
    assert r.host.node_errors == 0


# -- a node that is not there --------------------------------------------------------------
async def test_bring_up_names_the_node_missing_from_the_bus():
    spec = reference_spec()
    async with running_rig(spec, emulator_spec=without_node(spec, "ft_right"), bring_up=False) as r:
        with pytest.raises(RigError) as info:
            await r.rig.bring_up(presence_timeout_s=1.0)
        message = str(info.value)
        assert "ft_right (ft_board, node 4)" in message
        assert "present: gripper, table, ft_left, tactile_left, tactile_right" in message
        assert r.rig.presence["ft_left"].state == NmtState.PRE_OPERATIONAL
