"""Counters the broker keeps, for logs, the daemon's status and the tests.

One mutable instance per broker (``EmbeddedBroker.stats``), updated in place by the
connections and sessions; read it, do not write it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class BrokerStats:
    connections_accepted: int = 0       # TCP connections, CONNECT or not
    clients_connected: int = 0          # sessions with a connection now
    sessions_offline: int = 0           # sessions kept for a client that is away now
    sessions_resumed: int = 0           # CONNACKs with Session Present 1
    sessions_expired: int = 0           # kept sessions ended by their Session Expiry Interval
    auth_failures: int = 0              # CONNACK 0x86 / 0x87
    messages_received: int = 0          # PUBLISH packets routed (wills included)
    messages_sent: int = 0              # PUBLISH packets written to subscribers
    messages_dropped: int = 0           # expired, over a client's maximum packet size, or offline queue full
    messages_expired: int = 0           # of those: their Message Expiry Interval passed first
    offline_queue_full: int = 0         # of those: an offline session's queue was full
    acl_denied_publishes: int = 0
    acl_denied_subscribes: int = 0
    slow_consumer_disconnects: int = 0  # clients cut off with 0x97 for not reading
    malformed_disconnects: int = 0      # clients cut off for a malformed packet or protocol error
    keepalive_timeouts: int = 0         # clients cut off with 0x8D for going silent
    peak_backlog_bytes: int = 0         # the most bytes ever held for one client
