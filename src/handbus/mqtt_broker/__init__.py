"""The embedded MQTT broker hand-daemon starts when no --mqtt URL is given.

MQTT 5.0 and 3.1.1 over TCP on asyncio, with Mosquitto's password and ACL file formats;
docs/embedded_broker.md says what it supports and what it leaves out.
"""

from .acl import AccessControl, AclFileError
from .auth import PasswordFile, PasswordFileError
from .broker import EmbeddedBroker
from .stats import BrokerStats

__all__ = ["AccessControl", "AclFileError", "BrokerStats", "EmbeddedBroker", "PasswordFile",
           "PasswordFileError"]
