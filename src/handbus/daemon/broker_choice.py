"""hand-daemon's broker: an external one (--mqtt or $HANDBUS_MQTT_URL) or the embedded one.

An external URL means the embedded broker is not started, so its options (--broker-port,
--broker-password-file, --broker-acl-file) would be dropped without a word: a newcomer with
HANDBUS_MQTT_URL left in the shell gave --broker-port and wondered where the broker was. The
contradiction is refused (exit 2) with the two ways out.
"""

from __future__ import annotations

import os

ENV_URL = "HANDBUS_MQTT_URL"
DEFAULT_BROKER_PORT = 1883


def external_broker_source(args) -> str | None:
    """Which option names an external broker ("--mqtt", "$HANDBUS_MQTT_URL"), or None."""
    if args.mqtt:
        return "--mqtt"
    return f"${ENV_URL}" if os.environ.get(ENV_URL) else None


def refuse_two_brokers(parser, args) -> None:
    """parser.error (exit 2) when the embedded broker's options meet an external URL; then
    fills in the embedded broker's default port."""
    external = external_broker_source(args)
    given = [flag for flag, value in (("--broker-port", args.broker_port),
                                      ("--broker-password-file", args.broker_password_file),
                                      ("--broker-acl-file", args.broker_acl_file)) if value is not None]
    if external is not None and given:
        way_out = "drop --mqtt" if external == "--mqtt" else f"unset {ENV_URL}"
        parser.error(f"{' and '.join(given)} configure{'s' if len(given) == 1 else ''} the embedded broker, "
                     f"but {external} names an external broker (the embedded one is then not started): "
                     f"drop {given[0]}, or {way_out}")
    if args.broker_port is None:
        args.broker_port = DEFAULT_BROKER_PORT
