"""CiA 301 services every node on the hand bus speaks (CANopen drives and custom boards alike).

NMT master, heartbeat and EMCY consumers, an expedited SDO client, and the errors the device
drivers raise. All of it runs in the event-loop thread on top of ``handbus.bus.FramePump``.
"""

from handbus.devices.network.emcy import EmcyConsumer
from handbus.devices.network.errors import (
    DeviceFault,
    DeviceTimeout,
    LimitError,
    NotReady,
    PdoMappingError,
    SdoAbort,
    SdoError,
    SdoProtocolError,
    SdoTimeout,
    SdoValueError,
)
from handbus.devices.network.heartbeat import HeartbeatConsumer
from handbus.devices.network.nmt import NmtMaster
from handbus.devices.network.sdo_client import SdoClient

__all__ = [
    "DeviceFault", "DeviceTimeout", "EmcyConsumer", "HeartbeatConsumer", "LimitError",
    "NmtMaster", "NotReady", "PdoMappingError", "SdoAbort", "SdoClient", "SdoError",
    "SdoProtocolError", "SdoTimeout", "SdoValueError",
]
