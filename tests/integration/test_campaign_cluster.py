"""A campaign on a real Dask cluster on loopback, started the way a user starts one:
``dask scheduler`` and a separate ``dask worker tcp://...`` process, then ``python -m tools.campaign
--address``. The client is interrupted (SIGINT) and later killed (SIGKILL) midway; each time
``--resume`` continues, and in the end every run is stored exactly once, with its encounters once."""

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.tiny_campaign import tiny

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
PORTS = range(24100, 24400, 3)   # the campaign helper's block: scheduler, worker, nanny
N_FILES = 10
N_RANDOM = 2
TIMEOUT_S = 90.0


def free_ports() -> tuple[int, int, int]:
    for base in PORTS:
        socks = []
        try:
            for p in range(base, base + 3):
                s = socket.socket()
                s.bind(("127.0.0.1", p))
                socks.append(s)
            return base, base + 1, base + 2
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    pytest.skip("no free port triple in 24100-24399")


def rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f)]


def wait_rows(out: Path, n: int, proc: subprocess.Popen) -> int:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        have = len(rows(out / "runs.csv"))
        if have >= n:
            return have
        if proc.poll() is not None:
            pytest.fail(f"campaign exited {proc.returncode} with {have} runs stored:\n{proc.stderr.read()}")
        time.sleep(0.05)
    pytest.fail(f"fewer than {n} runs stored after {TIMEOUT_S} s")


@pytest.fixture
def cluster(tmp_path):
    """(address, env): a scheduler and a one-process worker, each its own CLI process; stopped after."""
    sched_port, worker_port, nanny_port = free_ports()
    env = {**os.environ, "PYTHONPATH": str(REPO), "MAVLINK20": "1"}
    address = f"tcp://127.0.0.1:{sched_port}"
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = [subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               str(sched_port), "--no-dashboard"], cwd=REPO, env=env,
                              stdout=subprocess.DEVNULL, stderr=open(logs / "scheduler.log", "w"),
                              start_new_session=True)]
    procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "1", "--nthreads",
                                   "1", "--host", "127.0.0.1", "--worker-port", str(worker_port), "--nanny-port",
                                   str(nanny_port), "--no-dashboard"], cwd=REPO, env=env,
                                  stdout=subprocess.DEVNULL, stderr=open(logs / "worker.log", "w"),
                                  start_new_session=True))
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while "Registered to" not in (logs / "worker.log").read_text():
            assert all(p.poll() is None for p in procs), (logs / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the worker did not register"
            time.sleep(0.1)
        yield address, env
    finally:
        for p in reversed(procs):   # each in its own session: the group is the CLI and what it spawned
            os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(p.pid, signal.SIGKILL)   # the nanny's worker child, if it outlived the nanny
            except ProcessLookupError:
                pass
            p.wait()


def test_that_a_cluster_campaign_killed_twice_and_resumed_stores_every_run_exactly_once(tmp_path, cluster):
    address, env = cluster
    scen = tmp_path / "scenarios"
    scen.mkdir()
    for i in range(N_FILES):
        (scen / f"tiny{i:02d}.toml").write_text(tiny(f"tiny{i:02d}", 14.0 + i, 120.0))   # own runs 14-23 m
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "tools.campaign", str(scen), "--random", str(N_RANDOM), "--family", "fast",
            "--seed", "3", "--out", str(out), "--address", address, "--quiet"]
    resume = [sys.executable, "-m", "tools.campaign", "--out", str(out), "--resume", "--address", address, "--quiet"]
    # a user's Ctrl-C reaches a process whose SIGINT is the default; a test run started from a background
    # job (`./run tests &`) inherits SIGINT ignored, and Python then never raises KeyboardInterrupt
    popen = dict(cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    first = subprocess.Popen(argv, **popen)
    wait_rows(out, 3, first)
    first.send_signal(signal.SIGINT)          # Ctrl-C
    _, err = first.communicate(timeout=TIMEOUT_S)
    assert first.returncode == 130, err
    after_first = len(rows(out / "runs.csv"))
    assert 3 <= after_first < N_FILES + N_RANDOM

    second = subprocess.Popen(resume, **popen)
    wait_rows(out, after_first + 2, second)
    second.kill()                            # a crash: no handler runs
    second.communicate(timeout=TIMEOUT_S)
    assert second.returncode == -signal.SIGKILL
    assert len(rows(out / "runs.csv")) < N_FILES + N_RANDOM, "the campaign ended before it was killed"

    third = subprocess.run(resume, timeout=TIMEOUT_S * 2, **popen)
    assert third.returncode in (0, 1), third.stderr
    assert "resuming:" in third.stderr

    stored = rows(out / "runs.csv")
    expected = {f"tiny{i:02d}" for i in range(N_FILES)} | {f"fast-3-{i:05d}" for i in range(N_RANDOM)}
    assert Counter(r["run_id"] for r in stored) == Counter(expected)   # every run, exactly once
    assert all(not r["error"] for r in stored), [r["error"] for r in stored if r["error"]]
    [worker] = {r["worker"] for r in stored}   # one worker process ran all: the cluster's, not a client
    assert worker.split(":")[1] not in (str(first.pid), str(second.pid))
    encounters = Counter((e["run_id"], e["vessel"], e["contact"]) for e in rows(out / "encounters.csv"))
    assert max(encounters.values()) == 1                                   # no encounter counted twice
    for i in range(N_FILES):
        assert encounters[(f"tiny{i:02d}", "own", "drifter")] == 1
    tiny_rows = [r for r in stored if r["run_id"].startswith("tiny")]
    assert all(r["passed"] == "True" and r["arrived"] == "1" for r in tiny_rows)
    for i in range(N_RANDOM):   # built on the worker from (seed, index); its file is here for re-running
        assert (out / "scenarios" / f"fast-3-{i:05d}.toml").exists()
    assert third.returncode == (0 if all(r["passed"] == "True" for r in stored) else 1)
