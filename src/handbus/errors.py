"""The root of every error handbus raises on purpose, so callers can catch ours only."""


class HandbusError(Exception):
    """Base class of handbus errors: the message always names the thing at fault."""


class ConfigError(HandbusError):
    """A configuration file or option is wrong (rig file, calibration file, bus options)."""


class ProtocolError(HandbusError):
    """A frame does not follow the wire protocol (wrong DLC, bad field, unknown command)."""
