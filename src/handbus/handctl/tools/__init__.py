"""Helpers the handctl tools share: opening a bus directly (``direct_bus``, taking the bus
lock so a tool never fights a daemon) and talking to a running daemon over MQTT
(``daemon_client``)."""
