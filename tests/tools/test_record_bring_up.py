"""`handctl record --direct` on a rig no host runs (the README's line after a bare `hand-sim`):
it used to record heartbeats only, 0 telemetry rows, exit 0, no word (issue 13). Now it says
what is missing and how to get it (exit 1), and --bring-up makes the recording the rig's host."""

from __future__ import annotations

import pytest

from handbus.recording import read_recording
from tools_fixtures import REFERENCE_RIG, hand_sim_on_a_free_port, handctl


@pytest.fixture(scope="module")
def bare_hand_sim():
    with hand_sim_on_a_free_port() as port:
        yield port


def test_a_recording_of_heartbeats_only_says_what_is_missing(bare_hand_sim, tmp_path):
    res = handctl("record", "--direct", "--rig", str(REFERENCE_RIG), "--port", str(bare_hand_sim),
                  "--out", str(tmp_path / "rec"), "--for", "2", lock_dir=tmp_path)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "no telemetry recorded" in res.stderr and "heartbeats only" in res.stderr
    assert "add --bring-up" in res.stderr and "hand-demo --no-spawn" in res.stderr


def test_bring_up_records_the_streams(bare_hand_sim, tmp_path):
    out = tmp_path / "rec"
    res = handctl("record", "--direct", "--bring-up", "--rig", str(REFERENCE_RIG), "--port", str(bare_hand_sim),
                  "--out", str(out), "--for", "3", lock_dir=tmp_path)
    recording = read_recording(out)
    kernel_drops = recording.manifest["transport"]["udp_kernel_drops"]
    assert res.returncode == (1 if kernel_drops else 0), res.stdout + res.stderr
    for device in ("gripper", "table", "ft_left", "ft_right"):
        assert recording.telemetry(device).num_rows > 50, device
    # then the plot the README shows next has something to plot
    plotted = handctl("plot", str(out), "--out", str(tmp_path / "rec.png"), lock_dir=tmp_path)
    assert plotted.returncode == 0, plotted.stderr
    assert (tmp_path / "rec.png").stat().st_size > 10_000


def test_bring_up_is_for_direct_only(tmp_path):
    res = handctl("record", "--bring-up", "--out", str(tmp_path / "r"), "--for", "1", lock_dir=tmp_path)
    assert res.returncode == 2 and "--bring-up is for --direct" in res.stderr
