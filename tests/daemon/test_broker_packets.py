"""The MQTT codec: every packet survives encode -> decode in both versions, and bad bytes
are refused with the reason code the broker disconnects with."""

import asyncio

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from handbus.mqtt_broker import packets as p

text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=20)
binary = st.binary(max_size=40)
packet_id = st.integers(1, 65535)
u16 = st.integers(0, 65535)
u32 = st.integers(0, 2**32 - 1)

publish_props = st.lists(st.one_of(
    st.tuples(st.just(p.Prop.PAYLOAD_FORMAT_INDICATOR), st.integers(0, 1)),
    st.tuples(st.just(p.Prop.MESSAGE_EXPIRY_INTERVAL), u32),
    st.tuples(st.just(p.Prop.CONTENT_TYPE), text),
    st.tuples(st.just(p.Prop.RESPONSE_TOPIC), text),
    st.tuples(st.just(p.Prop.CORRELATION_DATA), binary),
    st.tuples(st.just(p.Prop.SUBSCRIPTION_IDENTIFIER), st.integers(1, p.VARINT_MAX)),
    st.tuples(st.just(p.Prop.USER_PROPERTY), st.tuples(text, text)),
), max_size=8).map(lambda props: _unique(props))


def _unique(props):
    """Keep repeatable properties as drawn, the others once (as the standard requires)."""
    seen, out = set(), []
    for key, value in props:
        if key in (p.Prop.USER_PROPERTY, p.Prop.SUBSCRIPTION_IDENTIFIER) or key not in seen:
            out.append((key, value))
            seen.add(key)
    return out


def _roundtrip(packet, version):
    data = p.encode(packet, version)
    first, rest = data[0], data[1:]
    length, used = 0, 0
    for shift in (0, 7, 14, 21):
        byte = rest[used]
        used += 1
        length |= (byte & 0x7F) << shift
        if not byte & 0x80:
            break
    assert length == len(rest) - used, "remaining length must count the body exactly"
    return p.decode(first, rest[used:], version)


@settings(max_examples=150, deadline=None)
@given(topic=text.filter(bool), payload=st.binary(max_size=300), qos=st.integers(0, 2),
       retain=st.booleans(), pid=packet_id, props=publish_props)
def test_publish_roundtrips_with_properties_in_order(topic, payload, qos, retain, pid, props):
    packet = p.Publish(topic, payload, qos, retain, False, pid if qos else None, props)
    assert _roundtrip(packet, p.MQTT_5) == packet
    v3 = p.Publish(topic, payload, qos, retain, False, pid if qos else None, [])
    assert _roundtrip(v3, p.MQTT_311) == v3


@settings(max_examples=100, deadline=None)
@given(client_id=text, keep_alive=u16, clean=st.booleans(), user=st.none() | text,
       password=st.none() | binary, will_qos=st.integers(0, 2), has_will=st.booleans(),
       will_props=publish_props, expiry=u32)
def test_connect_roundtrips(client_id, keep_alive, clean, user, password, will_qos, has_will,
                            will_props, expiry):
    will = p.Will("will/t", b"gone", will_qos, True, will_props) if has_will else None
    packet = p.Connect(client_id, p.MQTT_5, clean, keep_alive, user, password, will,
                       [(p.Prop.SESSION_EXPIRY_INTERVAL, expiry), (p.Prop.RECEIVE_MAXIMUM, 10)])
    assert _roundtrip(packet, p.MQTT_5) == packet
    if user is not None or password is None:
        v3 = p.Connect(client_id, p.MQTT_311, clean, keep_alive, user, password,
                       p.Will("w", b"x", will_qos, False) if has_will else None)
        assert _roundtrip(v3, p.MQTT_311) == v3


@settings(max_examples=80, deadline=None)
@given(pid=packet_id, reason=st.sampled_from([0, 0x10, 0x80, 0x87, 0x92]),
       kind=st.sampled_from([p.PacketType.PUBACK, p.PacketType.PUBREC, p.PacketType.PUBREL,
                             p.PacketType.PUBCOMP]),
       filters=st.lists(st.tuples(text.filter(bool), st.integers(0, 2), st.booleans(),
                                  st.booleans(), st.integers(0, 2)), min_size=1, max_size=4))
def test_acks_and_subscriptions_roundtrip(pid, reason, kind, filters):
    assert _roundtrip(p.Ack(kind, pid, reason), p.MQTT_5) == p.Ack(kind, pid, reason)
    assert _roundtrip(p.Ack(kind, pid), p.MQTT_311) == p.Ack(kind, pid)
    subs = [(t, p.SubscriptionOptions(q, nl, rap, rh)) for t, q, nl, rap, rh in filters]
    packet = p.Subscribe(pid, subs, [(p.Prop.SUBSCRIPTION_IDENTIFIER, 7)])
    assert _roundtrip(packet, p.MQTT_5) == packet
    v3 = p.Subscribe(pid, [(t, p.SubscriptionOptions(q)) for t, q, *_ in filters])
    assert _roundtrip(v3, p.MQTT_311) == v3
    codes = [q for _, q, *_ in filters] + [0x87]
    assert _roundtrip(p.Suback(pid, codes), p.MQTT_5) == p.Suback(pid, codes)
    unsub = p.Unsubscribe(pid, [t for t, *_ in filters])
    assert _roundtrip(unsub, p.MQTT_5) == unsub
    assert _roundtrip(p.Unsuback(pid, [0, 0x11]), p.MQTT_5) == p.Unsuback(pid, [0, 0x11])
    assert _roundtrip(p.Unsuback(pid), p.MQTT_311) == p.Unsuback(pid)


def test_small_packets_roundtrip_and_empty_disconnect_means_success():
    for packet in (p.Pingreq(), p.Pingresp(), p.Disconnect(), p.Disconnect(0x97),
                   p.Connack(0, False, [(p.Prop.ASSIGNED_CLIENT_IDENTIFIER, "auto-1")])):
        assert _roundtrip(packet, p.MQTT_5) == packet
    assert p.encode(p.Disconnect(), p.MQTT_5) == b"\xe0\x00"
    assert p.encode(p.Connack(5), p.MQTT_311) == b"\x20\x02\x00\x05"


@pytest.mark.parametrize("value,encoded", [
    (0, b"\x00"), (127, b"\x7f"), (128, b"\x80\x01"), (16_383, b"\xff\x7f"),
    (16_384, b"\x80\x80\x01"), (2_097_151, b"\xff\xff\x7f"), (2_097_152, b"\x80\x80\x80\x01"),
    (268_435_455, b"\xff\xff\xff\x7f"),
])
def test_variable_byte_integer_boundaries_from_the_standard(value, encoded):
    # v5.0 table 1-1 "Size of Variable Byte Integer"
    assert p.encode_varint(value) == encoded
    assert p._Cursor(encoded).varint() == value


def test_varint_over_four_bytes_is_refused():
    with pytest.raises(ValueError):
        p.encode_varint(268_435_456)
    with pytest.raises(p.MqttError) as err:
        p._Cursor(b"\xff\xff\xff\xff\x01").varint()
    assert err.value.reason == p.Reason.MALFORMED_PACKET


@pytest.mark.parametrize("first,body,reason", [
    (0x30, b"\x00\x05ab", p.Reason.MALFORMED_PACKET),                 # topic runs past the end
    (0x30, b"\x00\x02\xc3\x28\x00", p.Reason.MALFORMED_PACKET),       # invalid UTF-8 topic
    (0x30, b"\x00\x02a\x00\x00", p.Reason.MALFORMED_PACKET),          # U+0000 in the topic
    (0x36, b"\x00\x01a\x00\x01\x00", p.Reason.MALFORMED_PACKET),      # QoS 3
    (0x32, b"\x00\x01a\x00\x00\x00", p.Reason.PROTOCOL_ERROR),        # packet id 0
    (0x30, b"\x00\x01a\x04\x01\x01\x01\x01", p.Reason.PROTOCOL_ERROR),  # payload format twice
    (0x30, b"\x00\x01a\x02\x7f\x00", p.Reason.MALFORMED_PACKET),      # unknown property 0x7f
    (0x80, b"\x00\x01\x00\x00\x01a\x00", p.Reason.MALFORMED_PACKET),  # SUBSCRIBE flags not 0010
    (0x82, b"\x00\x01\x00\x00\x01a\xc0", p.Reason.MALFORMED_PACKET),  # reserved option bits
    (0x82, b"\x00\x01\x00", p.Reason.PROTOCOL_ERROR),                 # SUBSCRIBE with no filter
    (0xc0, b"\x00", p.Reason.MALFORMED_PACKET),                       # PINGREQ with a body
    (0x00, b"", p.Reason.MALFORMED_PACKET),                           # reserved type 0
])
def test_malformed_packets_name_the_reason_to_disconnect_with(first, body, reason):
    with pytest.raises(p.MqttError) as err:
        p.decode(first, body, p.MQTT_5)
    assert err.value.reason == reason


def test_connect_with_unknown_protocol_level_is_unsupported_not_malformed():
    body = b"\x00\x04MQTT\x06\x02\x00\x3c\x00\x00\x00\x01a"
    with pytest.raises(p.UnsupportedProtocol) as err:
        p.decode_connect(body)
    assert err.value.level == 6
    with pytest.raises(p.MqttError) as err:
        p.decode_connect(b"\x00\x04MQTT\x05\x03\x00\x3c\x00\x00\x01a")  # reserved flag bit set
    assert err.value.reason == p.Reason.MALFORMED_PACKET


async def test_read_packet_refuses_an_oversized_length_before_reading_its_body():
    reader = asyncio.StreamReader()
    reader.feed_data(b"\x30\xff\xff\xff\x7f")       # claims 256 MiB and sends nothing more
    with pytest.raises(p.MqttError) as err:
        await asyncio.wait_for(p.read_packet(reader, 1 << 20), 5)
    assert err.value.reason == p.Reason.PACKET_TOO_LARGE
    reader = asyncio.StreamReader()
    reader.feed_data(p.encode(p.Pingreq()))
    reader.feed_eof()
    assert await p.read_packet(reader, 1 << 20) == (0xC0, b"")
    with pytest.raises(asyncio.IncompleteReadError):
        await p.read_packet(reader, 1 << 20)
