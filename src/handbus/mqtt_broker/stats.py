"""Counters the broker keeps, for logs, the daemon's status and the tests.

One mutable instance per broker (``EmbeddedBroker.stats``), updated in place by the
connections and sessions; read it, do not write it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class BrokerStats:
    connections_accepted: int = 0       # TCP connections, CONNECT or not
    clients_connected: int = 0          # sessions alive now
    auth_failures: int = 0              # CONNACK 0x86 / 0x87
    messages_received: int = 0          # PUBLISH packets routed (wills included)
    messages_sent: int = 0              # PUBLISH packets written to subscribers
    messages_dropped: int = 0           # expired before sending, or over a client's maximum packet size
    acl_denied_publishes: int = 0
    acl_denied_subscribes: int = 0
    slow_consumer_disconnects: int = 0  # clients cut off with 0x97 for not reading
    malformed_disconnects: int = 0      # clients cut off for a malformed packet or protocol error
    keepalive_timeouts: int = 0         # clients cut off with 0x8D for going silent
    peak_backlog_bytes: int = 0         # the most bytes ever held for one client
