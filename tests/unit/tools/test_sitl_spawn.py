"""tools.sitl.spawn and its stop handlers: a stop signal taken while a process starts loses nothing."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tools import sitl


@pytest.fixture
def stop_handlers():
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    sitl.install_stop_handlers()
    yield
    for sig, handler in previous.items():
        signal.signal(sig, handler)
    sitl._STOP.pending = None


def _blocked_signals(pid: int) -> int:
    """The SigBlk mask of a process, from /proc (bit n - 1 for signal n)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigBlk:"):
            return int(line.split()[1], 16)
    raise AssertionError(f"no SigBlk in /proc/{pid}/status")


def test_that_a_sigterm_taken_inside_popen_is_raised_once_the_child_is_in_the_callers_list(
        tmp_path, monkeypatch, stop_handlers):
    """The SIGTERM comes from inside Popen, after the child exists (where one to tools.sitl once left a
    companion running): the interrupt still comes, but only once the child is in ``into``; and the child
    does not inherit a blocked SIGTERM, so stop_all's SIGTERM ends it."""
    real_popen = subprocess.Popen
    masks = []

    def popen_then_sigterm(*args, **kwargs):
        p = real_popen(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)   # the handler runs here, inside "Popen"
        masks.append(_blocked_signals(p.pid))
        return p

    monkeypatch.setattr(sitl.subprocess, "Popen", popen_then_sigterm)
    started: list[subprocess.Popen] = []
    try:
        with pytest.raises(KeyboardInterrupt):
            sitl.spawn(["sleep", "30"], tmp_path / "child.log", into=started)
    finally:
        sitl.stop_all(started, grace_s=5.0)
    assert len(started) == 1
    assert not masks[0] & (1 << (signal.SIGTERM - 1))
    assert started[0].returncode == -signal.SIGTERM   # stopped by the SIGTERM, not the SIGKILL after the grace


def test_that_a_spawn_with_no_stop_signal_returns_the_process_and_raises_nothing(tmp_path, stop_handlers):
    started: list[subprocess.Popen] = []
    try:
        p = sitl.spawn(["sleep", "30"], tmp_path / "child.log", into=started)
    finally:
        sitl.stop_all(started, grace_s=5.0)
    assert started == [p]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_that_a_stop_signal_outside_a_spawn_raises_keyboard_interrupt_at_once(sig, stop_handlers):
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), sig)
        time.sleep(5.0)
    assert sitl._STOP.pending is None


def test_that_a_stop_signal_inside_a_held_block_is_raised_only_after_the_block_has_run_to_its_end(stop_handlers):
    """A run's clean-up is such a block: a second SIGTERM in it used to cut it short (sim_bridge and an
    ArduRover left running, their temp dirs kept)."""
    done = []
    with pytest.raises(KeyboardInterrupt), sitl.stops_held():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)        # the handler runs here: noted only
        done.append("first")
        with sitl.stops_held():   # nested (a spawn inside a clean-up): still held at its end
            pass
        done.append("second")
    assert done == ["first", "second"] and sitl._STOP.pending is None
