"""hand-sim's scheduling (handbus.realtime): with HANDBUS_RT_PRIORITY (hand-daemon --sim passes
its own environment on) or --rt-priority, the simulation thread, and only it, runs under
SCHED_FIFO when the process may; refused, it says so and runs at normal priority. With
HANDBUS_RT_CPUS, that thread alone is pinned to those CPUs."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from handbus.bus.config import free_udp_port
from handbus.realtime import enter_fifo

REFERENCE_RIG = Path(__file__).resolve().parents[2] / "rigs" / "reference.toml"
SCHED_FIFO = 1


def _policies(pid: int) -> dict[str, int]:
    """Thread name -> scheduling policy (field 41 of /proc/PID/task/TID/stat)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        name = (task / "comm").read_text().strip()
        out[f"{name}:{task.name}"] = int((task / "stat").read_text().rsplit(")", 1)[1].split()[38])
    return out


def _may_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except (OSError, AttributeError):
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


@pytest.mark.parametrize("how", ["env", "flag"])
def test_the_simulation_thread_alone_runs_under_sched_fifo_or_says_why_not(how):
    port = free_udp_port()
    extra, env = (["--rt-priority", "7"], {}) if how == "flag" else ([], {"HANDBUS_RT_PRIORITY": "7"})
    proc = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(REFERENCE_RIG),
                             "--interface", "udp_multicast", "--port", str(port), "-v", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **env})
    try:
        for line in proc.stdout:
            if line.strip() == "ready":
                break
        # the policy is set just after "ready": look until it is (or the refusal is logged)
        for _ in range(200):
            policies = _policies(proc.pid)
            if any(p == SCHED_FIFO for p in policies.values()):
                break
            time.sleep(0.02)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=10)
    main = next(p for name, p in policies.items() if name.endswith(f":{proc.pid}"))
    others = [p for name, p in policies.items() if not name.endswith(f":{proc.pid}")]
    if _may_use_fifo():
        assert main == SCHED_FIFO, policies
        assert "simulation thread runs under SCHED_FIFO priority 7" in stderr, stderr
    else:
        assert main != SCHED_FIFO and "stays at normal priority" in stderr, stderr
    assert others and SCHED_FIFO not in others, policies          # watchdog, control socket: normal


def test_a_bad_priority_is_refused_by_hand_sim_saying_what_to_give():
    # (HANDBUS_RT_PRIORITY's parsing: tests/daemon/test_daemon_control_thread.py)
    assert enter_fifo(None, "nothing") is False
    result = subprocess.run([sys.executable, "-m", "handbus.firmware_sim.cli", "--rt-priority", "0"],
                            capture_output=True, text=True)
    assert result.returncode == 2 and "not a SCHED_FIFO priority: give a whole number 1..99" in result.stderr


def _affinities(pid: int) -> dict[str, set[int]]:
    """Thread -> the CPUs it may run on (sched_getaffinity of each task)."""
    return {task.name: os.sched_getaffinity(int(task.name)) for task in Path(f"/proc/{pid}/task").iterdir()}


def test_rt_cpus_pin_the_simulation_thread_alone():
    last = (os.cpu_count() or 1) - 1
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "handbus.firmware_sim.cli", "--rig", str(REFERENCE_RIG),
                             "--interface", "udp_multicast", "--port", str(port), "-v"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "HANDBUS_RT_CPUS": str(last)})
    try:
        for line in proc.stdout:
            if line.strip() == "ready":
                break
        for _ in range(200):           # pinned just after "ready"
            affinities = _affinities(proc.pid)
            if affinities[str(proc.pid)] == {last}:
                break
            time.sleep(0.02)
    finally:
        proc.terminate()
        _, stderr = proc.communicate(timeout=10)
    assert affinities[str(proc.pid)] == {last}, affinities
    assert f"simulation thread runs on CPU(s) {last}" in stderr, stderr
    if last > 0:                        # the others keep what the process was given
        assert all(cpus == os.sched_getaffinity(0) for tid, cpus in affinities.items() if tid != str(proc.pid))
