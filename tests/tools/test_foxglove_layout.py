"""The shipped Foxglove layout is the one the generator makes for the reference rig, and
every topic it shows is a channel the live view advertises and an MCAP recording has."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

pytest.importorskip("foxglove")

from handbus.daemon.live_view import expected_topics  # noqa: E402
from handbus.recording.foxglove_layout import layout_json, main  # noqa: E402
from handbus.rig_catalog import packaged_rig  # noqa: E402
from handbus.rig_file import load_rig  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[2] / "docs" / "foxglove" / "reference.layout.json"


def _topics(node, out):
    if isinstance(node, dict):
        for key, value in node.items():
            if key in ("value", "imageTopic", "topicPath") and isinstance(value, str):
                out.add(re.match(r"(/[^.]+)", value).group(1))
            _topics(value, out)
    elif isinstance(node, list):
        for item in node:
            _topics(item, out)
    return out


def test_shipped_layout_is_the_generated_one_and_shows_only_real_channels(tmp_path):
    spec = load_rig(packaged_rig("reference"))
    assert SHIPPED.read_text() == layout_json(spec), "regenerate: python -m handbus.recording.foxglove_layout " \
                                                      "--out docs/foxglove/reference.layout.json"
    layout = json.loads(SHIPPED.read_text())
    shown = _topics(layout, set())
    channels = expected_topics(spec)
    assert shown <= set(channels), sorted(shown - set(channels))
    panels = [p["panelType"] for p in _panels(layout["content"])]
    assert panels.count("Image") == 2 and "Plot" in panels and "RawMessages" in panels
    assert {"/grasp", "/ft_left/wrench", "/tactile_left/image", "/gripper/motor"} <= shown
    out = tmp_path / "three.json"
    assert main(["--rig", "three_finger", "--out", str(out)]) == 0
    assert _topics(json.loads(out.read_text()), set()) <= set(expected_topics(load_rig(packaged_rig("three_finger"))))


def _panels(node):
    if node.get("type") == "panel":
        yield node
    for item in node.get("items", []):
        yield from _panels(item["content"])
