"""hand-daemon refuses an external broker URL together with the embedded broker's options
(issue 13: $HANDBUS_MQTT_URL silently disabled the embedded broker even with --broker-port).
Refused by the option check, before any rig or broker starts: exit 2 with the way out."""

from __future__ import annotations

import pytest

from handbus.daemon.main import main


def _refusal(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 2
    return capsys.readouterr().err


def test_the_environment_url_with_broker_port_is_refused_naming_both(monkeypatch, capsys):
    monkeypatch.setenv("HANDBUS_MQTT_URL", "mqtt://127.0.0.1:9")
    err = _refusal(capsys, ["--sim", "--broker-port", "18830"])
    assert "--broker-port configures the embedded broker, but $HANDBUS_MQTT_URL names an external broker" in err
    assert "drop --broker-port, or unset HANDBUS_MQTT_URL" in err


def test_mqtt_with_the_embedded_brokers_files_is_refused(monkeypatch, capsys, tmp_path):
    monkeypatch.delenv("HANDBUS_MQTT_URL", raising=False)
    acl = tmp_path / "acl"
    acl.write_text("")
    err = _refusal(capsys, ["--sim", "--mqtt", "mqtt://127.0.0.1:9", "--broker-acl-file", str(acl)])
    assert "--broker-acl-file configures the embedded broker, but --mqtt names an external broker" in err
    assert "drop --mqtt" in err


def test_the_default_port_alone_is_no_contradiction(monkeypatch):
    from handbus.daemon.broker_choice import refuse_two_brokers
    import argparse

    monkeypatch.setenv("HANDBUS_MQTT_URL", "mqtt://127.0.0.1:9")
    args = argparse.Namespace(mqtt=None, broker_port=None, broker_password_file=None, broker_acl_file=None)
    refuse_two_brokers(argparse.ArgumentParser(), args)       # no error: nothing of the embedded broker given
    assert args.broker_port == 1883
