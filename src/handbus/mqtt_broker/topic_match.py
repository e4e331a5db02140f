"""Topic names, topic filters and how they match (MQTT v5.0 section 4.7).

- ``+`` matches exactly one level, ``#`` the rest (including none: ``a/#`` matches ``a``).
- Topics starting with ``$`` are not matched by a filter whose first level is a wildcard,
  so ``#`` never delivers ``$SYS/...`` (section 4.7.2).
- ``filter_covered_by`` answers the ACL question for SUBSCRIBE: does every topic the
  subscription could deliver also match the ACL's topic? (``handbus/v1/#`` covers
  ``handbus/v1/rig/+/x`` but not ``#``.)
"""

from __future__ import annotations


def valid_topic_name(topic: str) -> bool:
    """A topic a PUBLISH may name: non-empty and without wildcards."""
    return bool(topic) and "+" not in topic and "#" not in topic


def valid_topic_filter(topic_filter: str) -> bool:
    """``+`` and ``#`` only as whole levels, ``#`` only last."""
    if not topic_filter:
        return False
    levels = topic_filter.split("/")
    for index, level in enumerate(levels):
        if "#" in level and (level != "#" or index != len(levels) - 1):
            return False
        if "+" in level and level != "+":
            return False
    return True


def topic_matches(topic_filter: str, topic: str) -> bool:
    """Whether a message on ``topic`` is delivered to a subscription on ``topic_filter``."""
    return levels_match(tuple(topic_filter.split("/")), tuple(topic.split("/")))


def levels_match(filter_levels: tuple[str, ...], topic_levels: tuple[str, ...]) -> bool:
    """``topic_matches`` on topics already split at "/" (the broker splits each
    subscription once and each message once, not once per comparison)."""
    if topic_levels[0][:1] == "$" and filter_levels[0] in ("+", "#"):
        return False
    for index, level in enumerate(filter_levels):
        if level == "#":
            return True
        if index >= len(topic_levels):
            return False
        if level != "+" and level != topic_levels[index]:
            return False
    return len(filter_levels) == len(topic_levels)


def filter_covered_by(topic_filter: str, acl_topic: str) -> bool:
    """Whether every topic ``topic_filter`` matches is also matched by ``acl_topic``."""
    if topic_filter.startswith("$") and acl_topic[:1] in ("+", "#"):
        return False
    sub_levels = topic_filter.split("/")
    acl_levels = acl_topic.split("/")
    for index, acl_level in enumerate(acl_levels):
        if acl_level == "#":
            return True
        if index >= len(sub_levels):
            return False
        sub_level = sub_levels[index]
        if sub_level == "#":
            return False        # the subscription reaches deeper than this ACL level allows
        if acl_level != "+" and acl_level != sub_level:
            return False        # a literal ACL level covers only the same literal
    return len(sub_levels) == len(acl_levels)
