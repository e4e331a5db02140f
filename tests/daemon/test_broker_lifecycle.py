"""Starting and stopping the broker, TLS, and its configuration errors."""

import socket
import ssl
import subprocess

import pytest

from handbus.mqtt_broker import EmbeddedBroker
from handbus.mqtt_broker import packets as p

from broker_fixtures import RawClient, mosquitto_sub, next_message, read_lines, stop_process, \
    v5_client, wait_for_subscription


async def test_stop_tells_clients_and_frees_the_port():
    broker = EmbeddedBroker()
    await broker.start()
    port = broker.port
    raw, _ = await RawClient.connect(port, "still-here")
    await broker.stop()
    assert await raw.until_closed() == [p.Disconnect(p.Reason.SERVER_SHUTTING_DOWN)]
    assert broker.sessions == {}
    async with EmbeddedBroker(port=port) as again:           # the same port is free again
        assert again.port == port


async def test_busy_port_error_says_what_to_do():
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        with pytest.raises(OSError, match="pick another port"):
            await EmbeddedBroker(port=holder.getsockname()[1]).start()


def test_configuration_errors_name_the_fix(tmp_path):
    with pytest.raises(ValueError, match="needs a password_file"):
        EmbeddedBroker(allow_anonymous=False)
    with pytest.raises(ValueError, match="0..65535"):
        EmbeddedBroker(port=70000)
    with pytest.raises(ValueError, match="mosquitto_passwd -c"):
        EmbeddedBroker(password_file=tmp_path / "absent")
    with pytest.raises(RuntimeError, match="await broker.start"):
        EmbeddedBroker().port


@pytest.fixture(scope="module")
def certificate(tmp_path_factory):
    directory = tmp_path_factory.mktemp("tls")
    cert, key = directory / "broker.crt", directory / "broker.key"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2",
                    "-subj", "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True)
    return cert, key


async def test_tls_with_aiomqtt_and_mosquitto_sub(certificate):
    cert, key = certificate
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    server.load_cert_chain(cert, key)
    client = ssl.create_default_context(cafile=str(cert))
    async with EmbeddedBroker(ssl_context=server) as broker:
        sub = await mosquitto_sub(broker, "-V", "mqttv5", "--cafile", str(cert), "-t", "tls/#",
                                  "-v", "-i", "tls-sub")
        try:
            await wait_for_subscription(broker, "tls/#")
            async with v5_client(broker, "tls-pub", tls_context=client) as pub:
                await pub.subscribe("tls/#", qos=1)
                await pub.publish("tls/hello", b"encrypted", qos=1)
                assert (await next_message(pub)).payload == b"encrypted"
            assert await read_lines(sub, 1) == ["tls/hello encrypted"]
        finally:
            await stop_process(sub)
        plain = await RawClient.open(broker.port)              # plain MQTT on a TLS port
        plain.send(p.Connect("plain"))
        assert await plain.until_closed() == []
