"""HeartbeatConsumer, EmcyConsumer and NmtMaster against a scripted node on a virtual bus."""

from __future__ import annotations

import asyncio

import pytest
from test_dev_cia402_peer import bus_with_peer, until

from handbus.devices.network import DeviceTimeout, EmcyConsumer, HeartbeatConsumer, NmtMaster
from handbus.protocol.emcy import EmcyCode
from handbus.protocol.nmt import NmtCommand, NmtState

NODE = 5


def consumer(pump, **kwargs) -> HeartbeatConsumer:
    kwargs.setdefault("timeout_s", 0.05)
    return HeartbeatConsumer(pump, NODE, name="ft_left", **kwargs)


async def test_tracks_state_and_reports_changes():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        changes = []
        hb = consumer(pump, timeout_s=5.0, on_state=lambda old, new: changes.append((old, new)))
        peer.heartbeat(NmtState.PRE_OPERATIONAL)
        peer.heartbeat(NmtState.PRE_OPERATIONAL)
        peer.heartbeat(NmtState.OPERATIONAL)
        await until(lambda: hb.received == 3)
        assert hb.state == NmtState.OPERATIONAL and hb.alive
        assert hb.last_seen is not None
        assert changes == [(None, NmtState.PRE_OPERATIONAL),
                           (NmtState.PRE_OPERATIONAL, NmtState.OPERATIONAL)]
        hb.close()


async def test_timeout_calls_back_once_and_recovers():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        lost = asyncio.Event()
        calls = []
        hb = consumer(pump, on_timeout=lambda: (calls.append(1), lost.set()))
        peer.heartbeat()
        await until(lambda: hb.alive)
        async with asyncio.timeout(5):
            await lost.wait()
        assert not hb.alive and hb.timeouts == 1
        await asyncio.sleep(0.15)           # more timeout periods pass: still one report
        assert calls == [1]
        peer.heartbeat()
        await until(lambda: hb.alive)
        lost.clear()
        async with asyncio.timeout(5):
            await lost.wait()               # the next loss is reported again
        assert calls == [1, 1]
        hb.close()


async def test_steady_heartbeats_never_time_out():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        calls = []
        # a generous timeout against a fast heartbeat: only a broken rearm would fire
        hb = consumer(pump, timeout_s=0.5, on_timeout=lambda: calls.append(1))
        for _ in range(40):
            peer.heartbeat()
            await asyncio.sleep(0.01)
        assert calls == [] and hb.alive
        hb.close()


async def test_start_monitoring_times_out_a_node_that_never_appears():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        lost = asyncio.Event()
        hb = consumer(pump, on_timeout=lost.set)
        hb.start_monitoring()
        async with asyncio.timeout(5):
            await lost.wait()
        assert hb.state is None and not hb.alive
        hb.close()


async def test_boot_up_is_surfaced_as_an_event():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        boots = []
        hb = consumer(pump, timeout_s=5.0, on_boot_up=lambda: boots.append(hb.state))
        peer.heartbeat(NmtState.OPERATIONAL)
        await until(lambda: hb.received == 1)
        NmtMaster(pump).reset_node(NODE)       # the peer reboots: boot-up, then pre-op
        await until(lambda: hb.boot_ups == 1)
        assert boots == [NmtState.BOOT_UP]
        peer.heartbeat()
        assert await hb.wait_for_state(NmtState.PRE_OPERATIONAL, timeout=5) == NmtState.PRE_OPERATIONAL
        hb.close()


async def test_wait_for_state_and_its_timeout():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        hb = consumer(pump, timeout_s=5.0)
        waiter = asyncio.create_task(hb.wait_for_state(NmtState.OPERATIONAL, timeout=5))
        await asyncio.sleep(0)
        peer.heartbeat(NmtState.PRE_OPERATIONAL)
        await until(lambda: hb.received == 1)
        assert not waiter.done()
        peer.heartbeat(NmtState.OPERATIONAL)
        assert await waiter == NmtState.OPERATIONAL
        with pytest.raises(DeviceTimeout, match="ft_left.*STOPPED.*last state OPERATIONAL"):
            await hb.wait_for_state(NmtState.STOPPED, timeout=0.02)
        hb.close()


async def test_malformed_heartbeats_are_counted_and_ignored():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        hb = consumer(pump, timeout_s=5.0)
        hb_id = 0x700 + NODE
        peer.send_raw(hb_id, b"\x05\x00")   # DLC 2
        peer.send_raw(hb_id, b"\x33")       # not an NMT state
        peer.send_raw(hb_id, b"")
        peer.heartbeat(NmtState.STOPPED)
        await until(lambda: hb.received == 1)
        assert hb.malformed == 3 and hb.state == NmtState.STOPPED
        assert pump.counters.callback_errors == 0
        hb.close()


async def test_emcy_decoding_history_and_callback():
    async with bus_with_peer(NODE, heartbeat=False) as (pump, peer):
        seen = []
        emcy = EmcyConsumer(pump, NODE, name="amp", on_emcy=seen.append, history_len=2)
        peer.emcy(EmcyCode.OVERCURRENT, 0x03)
        peer.send_raw(0x080 + NODE, b"\x10\x23")         # DLC 2: malformed
        peer.emcy(EmcyCode.RPDO_TIMEOUT, 0x11)
        peer.emcy(EmcyCode.NO_ERROR, 0x00)
        await until(lambda: emcy.received == 3)
        assert [(e.code, e.error_register) for e in seen] == [
            (EmcyCode.OVERCURRENT, 0x03), (EmcyCode.RPDO_TIMEOUT, 0x11), (EmcyCode.NO_ERROR, 0)]
        assert seen[0].name == "OVERCURRENT"
        assert [e.code for _, e in emcy.history] == [EmcyCode.RPDO_TIMEOUT, EmcyCode.NO_ERROR]
        assert emcy.last.code == EmcyCode.NO_ERROR and emcy.malformed == 1
        emcy.close()


async def test_nmt_master_frames():
    async with bus_with_peer(NODE, operational=False) as (pump, peer):
        nmt = NmtMaster(pump)
        nmt.start(NODE)
        nmt.enter_pre_operational()
        nmt.stop(NODE)
        nmt.send(NmtCommand.RESET_COMMUNICATION, 7)
        await until(lambda: len([m for m in peer.rx if m.arbitration_id == 0]) == 4)
        frames = [bytes(m.data) for m in peer.rx if m.arbitration_id == 0]
        assert frames == [b"\x01\x05", b"\x80\x00", b"\x02\x05", b"\x82\x07"]
        assert peer.nmt == NmtState.STOPPED
        with pytest.raises(ValueError):
            nmt.send(NmtCommand.START, 128)
