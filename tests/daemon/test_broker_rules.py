"""Topic matching, Mosquitto password files (made by mosquitto_passwd) and ACL files."""

import subprocess
from pathlib import Path

import pytest

from handbus.mqtt_broker import AccessControl, AclFileError, PasswordFile, PasswordFileError
from handbus.mqtt_broker.topic_match import (filter_covered_by, topic_matches, valid_topic_filter,
                                            valid_topic_name)

from broker_fixtures import ACL_TEXT


@pytest.mark.parametrize("topic_filter,topic,expected", [
    ("sport/tennis/player1/#", "sport/tennis/player1", True),        # v5.0 4.7.1.2 examples
    ("sport/tennis/player1/#", "sport/tennis/player1/ranking", True),
    ("sport/#", "sport", True),
    ("sport/tennis/+", "sport/tennis/player1", True),
    ("sport/tennis/+", "sport/tennis/player1/ranking", False),
    ("sport/+", "sport", False),
    ("sport/+", "sport/", True),
    ("+/+", "/finance", True),
    ("/+", "/finance", True),
    ("+", "/finance", False),
    ("#", "$SYS/uptime", False),                                      # 4.7.2: $ topics
    ("+/monitor/Clients", "$SYS/monitor/Clients", False),
    ("$SYS/#", "$SYS/monitor/Clients", True),
    ("$SYS/monitor/+", "$SYS/monitor/Clients", True),
    ("handbus/v1/+/cmd/+", "handbus/v1/rig1/cmd/jog", True),
    ("handbus/v1/+/cmd/+", "handbus/v1/rig1/reply/x", False),
])
def test_topic_matching_follows_the_standard(topic_filter, topic, expected):
    assert topic_matches(topic_filter, topic) is expected


def test_filters_and_names_are_validated():
    for good in ("#", "+", "a/+/b", "a/#", "+/+/#", "/"):
        assert valid_topic_filter(good), good
    for bad in ("", "a#", "a/#/b", "a+", "a/b+/c", "##"):
        assert not valid_topic_filter(bad), bad
    assert valid_topic_name("a/b") and not valid_topic_name("a/+") and not valid_topic_name("")


@pytest.mark.parametrize("topic_filter,acl_topic,expected", [
    ("handbus/v1/rig1/#", "handbus/v1/#", True),
    ("handbus/v1/+/status", "handbus/v1/#", True),
    ("handbus/v1", "handbus/v1/#", True),            # a/# matches a
    ("#", "handbus/v1/#", False),
    ("handbus/#", "handbus/v1/#", False),
    ("handbus/v1/rig1/reply/me", "handbus/v1/+/reply/#", True),
    ("handbus/v1/+/reply/#", "handbus/v1/+/reply/#", True),
    ("handbus/v1/rig1/cmd/jog", "handbus/v1/+/reply/#", False),
    ("a/+", "a/b", False),
    ("$SYS/#", "#", False),
])
def test_subscription_is_covered_only_if_all_its_topics_are(topic_filter, acl_topic, expected):
    assert filter_covered_by(topic_filter, acl_topic) is expected


def test_password_file_from_mosquitto_passwd_pbkdf2_and_sha512(tmp_path):
    path = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(path), "alice", "s3cret"], check=True)
    subprocess.run(["mosquitto_passwd", "-H", "sha512", "-b", str(path), "bob", "hunter2"], check=True)
    text = path.read_text()
    assert "alice:$7$" in text and "bob:$6$" in text        # both hash kinds really present
    passwords = PasswordFile.load(path)
    assert passwords.users == ["alice", "bob"]
    assert passwords.check("alice", b"s3cret")
    assert passwords.check("bob", b"hunter2")
    assert not passwords.check("alice", b"hunter2")
    assert not passwords.check("alice", b"")
    assert not passwords.check("alice", None)
    assert not passwords.check("carol", b"s3cret")


def test_plain_text_password_file_is_refused_with_the_fix(tmp_path):
    path = tmp_path / "passwd"
    path.write_text("# accounts\nalice:plaintext\n")
    with pytest.raises(PasswordFileError, match=r"line 2.*mosquitto_passwd -U"):
        PasswordFile.load(path)
    with pytest.raises(PasswordFileError, match="mosquitto_passwd -c"):
        PasswordFile.load(tmp_path / "missing")


def test_contract_acl_operator_viewer_daemon():
    acl = AccessControl.parse(ACL_TEXT)
    operator = acl.for_client("operator", "op-1")
    viewer = acl.for_client("viewer", "handctl-7")
    anonymous = acl.for_client(None, "anon")
    assert operator.may_publish("handbus/v1/rig1/cmd/jog")
    assert operator.may_subscribe("handbus/v1/rig1/#")
    assert not viewer.may_publish("handbus/v1/rig1/cmd/jog")
    assert viewer.may_publish("handbus/v1/rig1/reply/handctl-7")
    assert viewer.may_read("handbus/v1/rig1/telemetry/ft")
    assert viewer.may_subscribe("handbus/v1/rig1/reply/handctl-7")
    assert not viewer.may_subscribe("#")
    assert not anonymous.may_publish("handbus/v1/rig1/cmd/jog")
    assert not anonymous.may_subscribe("handbus/v1/#")
    assert not acl.for_client("stranger", "x").may_read("handbus/v1/rig1/status")


def test_patterns_anonymous_section_and_deny():
    acl = AccessControl.parse(
        "topic read public/#\n"
        "user alice\ntopic readwrite data/#\ntopic deny data/secret/#\n"
        "pattern write clients/%u/%c/out\npattern read private/%c\n")
    anon = acl.for_client(None, "c1")
    assert anon.may_read("public/news") and not anon.may_publish("public/news")
    assert anon.may_read("private/c1") and not anon.may_read("private/c2")
    assert not anon.may_publish("clients/None/c1/out")      # %u patterns skip anonymous clients
    alice = acl.for_client("alice", "c9")
    assert not alice.may_read("public/news")                # the anonymous section is not hers
    assert alice.may_publish("data/x") and not alice.may_publish("data/secret/key")
    assert not alice.may_read("data/secret/key")
    assert not alice.may_subscribe("data/secret/#")
    assert alice.may_publish("clients/alice/c9/out") and not alice.may_publish("clients/alice/c8/out")
    # a client id with wildcards cannot widen the pattern it is substituted into
    assert not acl.for_client("alice", "#").may_read("private/anything")


def test_bad_acl_lines_are_named():
    with pytest.raises(AclFileError, match="line 2.*unknown keyword 'topics'"):
        AccessControl.parse("user a\ntopics read x\n", "acl")
    with pytest.raises(AclFileError, match="line 1.*needs a topic"):
        AccessControl.parse("topic read\n", "acl")
    with pytest.raises(AclFileError, match="not a valid topic filter"):
        AccessControl.parse("topic read a/#/b\n", "acl")


def test_the_repository_acl_keeps_viewers_off_the_command_topics():
    """config/mosquitto/acl (the example Mosquitto uses) read by the embedded broker."""
    acl = AccessControl.load(Path(__file__).resolve().parents[2] / "config" / "mosquitto" / "acl")
    viewer = acl.for_client("viewer", "handctl-1")
    for command in ("jog", "grasp", "estop", "info"):
        assert not viewer.may_publish(f"handbus/v1/reference/cmd/{command}")
    assert viewer.may_publish("handbus/v1/reference/reply/handctl-1")
    assert viewer.may_subscribe("handbus/v1/reference/#")
    for account in ("operator", "daemon"):
        rules = acl.for_client(account, account)
        assert rules.may_publish("handbus/v1/reference/cmd/jog")
        assert rules.may_subscribe("handbus/v1/reference/cmd/+")
    assert not acl.for_client(None, "anon").may_read("handbus/v1/reference/status")
