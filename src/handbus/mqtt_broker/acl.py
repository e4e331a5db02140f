"""Topic access rules from a Mosquitto ``acl_file``.

The format Mosquitto documents for ``acl_file`` (mosquitto.conf(5)):

    # comment
    topic read $SYS/#               <- before any "user" line: applies to anonymous clients
    user operator
    topic readwrite handbus/v1/#    <- applies to the user named above
    pattern write clients/%c/#      <- applies to every client, %u = user name, %c = client id

The access word is ``read``, ``write``, ``readwrite`` (the default when omitted) or
``deny``; the topic is the rest of the line and may contain wildcards. As in Mosquitto 2,
a matching ``deny`` wins over any grant, a client with no matching grant is refused, and
``read`` also grants SUBSCRIBE to any filter the rule's topic covers (every topic the
filter matches is matched by the rule). A pattern is skipped for a client whose user name
or client id contains ``+``, ``#`` or ``/`` so an id cannot widen the rule it is put into.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from .topic_match import filter_covered_by, topic_matches, valid_topic_filter

READ, WRITE = 1, 2
_ACCESS_WORDS = {"read": READ, "write": WRITE, "readwrite": READ | WRITE, "deny": 0}


class AclFileError(ValueError):
    """The ACL file cannot be used; the message names the line and the fix."""


@dataclass(frozen=True)
class Rule:
    access: int             # READ | WRITE bits; 0 = deny
    topic: str


class ClientRules:
    """The rules that apply to one connected client, resolved once at CONNECT."""

    def __init__(self, rules: list[Rule]):
        self._denies = [rule.topic for rule in rules if rule.access == 0]
        self._reads = [rule.topic for rule in rules if rule.access & READ]
        self._writes = [rule.topic for rule in rules if rule.access & WRITE]

    def may_publish(self, topic: str) -> bool:
        return self._allowed(topic, self._writes)

    def may_read(self, topic: str) -> bool:
        return self._allowed(topic, self._reads)

    def may_subscribe(self, topic_filter: str) -> bool:
        if any(filter_covered_by(topic_filter, deny) for deny in self._denies):
            return False
        return any(filter_covered_by(topic_filter, grant) for grant in self._reads)

    def _allowed(self, topic: str, grants: list[str]) -> bool:
        if any(topic_matches(deny, topic) for deny in self._denies):
            return False
        return any(topic_matches(grant, topic) for grant in grants)


class AccessControl:
    """All rules of one ACL file."""

    def __init__(self, anonymous: list[Rule], users: dict[str, list[Rule]],
                 patterns: list[Rule], source: str = "<memory>"):
        self.anonymous = anonymous
        self.users = users
        self.patterns = patterns
        self.source = source

    @classmethod
    def load(cls, path: Path) -> "AccessControl":
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise AclFileError(f"cannot read ACL file {path}: {exc.strerror}") from None
        return cls.parse(text, str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<memory>") -> "AccessControl":
        anonymous: list[Rule] = []
        users: dict[str, list[Rule]] = {}
        patterns: list[Rule] = []
        current = anonymous
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            where = f"{source} line {number}"
            keyword, _, rest = line.partition(" ")
            rest = rest.strip()
            if keyword == "user":
                if not rest:
                    raise AclFileError(f"{where}: 'user' needs a user name")
                current = users.setdefault(rest, [])
            elif keyword in ("topic", "pattern"):
                rule = _parse_rule(rest, where, keyword)
                (patterns if keyword == "pattern" else current).append(rule)
            else:
                raise AclFileError(f"{where}: unknown keyword '{keyword}' (expected user, "
                                   f"topic or pattern)")
        return cls(anonymous, users, patterns, source)

    def for_client(self, username: str | None, client_id: str) -> ClientRules:
        rules = list(self.anonymous if username is None else self.users.get(username, []))
        for pattern in self.patterns:
            topic = pattern.topic
            if "%u" in topic:
                if username is None or _widens(username):
                    continue
                topic = topic.replace("%u", username)
            if "%c" in topic:
                if _widens(client_id):
                    continue
                topic = topic.replace("%c", client_id)
            rules.append(Rule(pattern.access, topic))
        return ClientRules(rules)


def _widens(value: str) -> bool:
    return any(char in value for char in "+#/")


def _parse_rule(rest: str, where: str, keyword: str) -> Rule:
    first, _, remainder = rest.partition(" ")
    if first in _ACCESS_WORDS:
        access, topic = _ACCESS_WORDS[first], remainder.strip()
    else:
        access, topic = READ | WRITE, rest
    if not topic:
        raise AclFileError(f"{where}: '{keyword}' needs a topic, e.g. '{keyword} read handbus/v1/#'")
    if not valid_topic_filter(topic.replace("%u", "u").replace("%c", "c")):
        raise AclFileError(f"{where}: '{topic}' is not a valid topic filter ('+' and '#' must be "
                           f"whole levels, '#' last)")
    return Rule(access, topic)
