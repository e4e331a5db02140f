"""The host side of "the drives stop when the host dies": the driver writes the drive's
consumer heartbeat 0x1016 at bring-up (and clears it on a clean close), and the host
produces the heartbeat the drive watches. Against the scripted peer on a virtual bus.

Before this the driver never wrote 0x1016 and the host sent no heartbeat at all."""

from __future__ import annotations

import asyncio

import pytest
from test_dev_cia402_peer import bus_with_peer, until

from handbus.devices.cia402 import DriveLimits, ServoAmp
from handbus.devices.network import HeartbeatProducer
from handbus.errors import ConfigError
from handbus.protocol import od_index as odi
from handbus.protocol.eds import ObjectDictionary, packaged_eds
from handbus.protocol.nmt import NmtState

NODE = 3
LIMITS = DriveLimits(max_velocity=50.0, max_current=1.5)


def amp(pump, **kwargs) -> ServoAmp:
    return ServoAmp(pump, NODE, name="finger", limits=LIMITS, heartbeat_timeout_s=1.5, **kwargs)


async def test_configure_makes_the_drive_watch_the_host_heartbeat():
    async with bus_with_peer(NODE) as (pump, peer):
        drive = amp(pump, master_node_id=127, consumer_heartbeat_s=0.08)
        await drive.configure()
        assert peer.values[(odi.CONSUMER_HEARTBEAT, 1)] == 127 << 16 | 80
        await drive.release_host_watch()
        assert peer.values[(odi.CONSUMER_HEARTBEAT, 1)] == 0


async def test_without_a_host_heartbeat_configure_clears_a_stale_entry():
    async with bus_with_peer(NODE) as (pump, peer):
        peer.values[(odi.CONSUMER_HEARTBEAT, 1)] = 100 << 16 | 50     # left by another host
        await amp(pump).configure()
        assert peer.values[(odi.CONSUMER_HEARTBEAT, 1)] == 0


async def test_a_drive_without_0x1016_is_refused_unless_the_rig_file_says_so():
    full = packaged_eds("servo_amp.eds", NODE)
    od = ObjectDictionary({k: e for k, e in full.entries.items() if k[0] != odi.CONSUMER_HEARTBEAT}, full.source)
    async with bus_with_peer(NODE) as (pump, peer):
        drive = amp(pump, eds=od, master_node_id=127, consumer_heartbeat_s=0.08)
        with pytest.raises(ConfigError, match="no consumer heartbeat 0x1016.*consumer_heartbeat_ms = 0"):
            await drive.configure()
        drive.close()
        quiet = amp(pump, eds=od)                      # not asked to watch the host: fine
        await quiet.configure()
        assert quiet.configured


async def test_an_entry_that_does_not_fit_0x1016_is_named():
    async with bus_with_peer(NODE) as (pump, peer):
        with pytest.raises(ConfigError, match="65535 ms"):
            await amp(pump, master_node_id=127, consumer_heartbeat_s=70.0).configure()


async def test_the_host_heartbeat_is_its_node_id_and_operational():
    async with bus_with_peer(NODE) as (pump, peer):
        producer = HeartbeatProducer(pump, 127, 0.01)
        producer.start()
        await until(lambda: len([m for m in peer.rx if m.arbitration_id == 0x77F]) >= 3)
        await producer.stop()
        beats = [m for m in peer.rx if m.arbitration_id == 0x77F]
        assert all(bytes(m.data) == bytes([NmtState.OPERATIONAL]) for m in beats)
        count = len(beats)
        await asyncio.sleep(0.05)
        assert len([m for m in peer.rx if m.arbitration_id == 0x77F]) == count      # stopped
        assert not producer.running and producer.sent == count


@pytest.mark.parametrize("node_id, period", [(0, 0.02), (128, 0.02), (127, 0.0)])
def test_the_producer_refuses_what_cia_301_does_not_allow(node_id, period):
    with pytest.raises(ValueError):
        HeartbeatProducer(None, node_id, period)
