import os
from pathlib import Path

import pytest

# pymavlink must see this before its first import anywhere in the test session (MAVLink 2 has AIS_VESSEL).
os.environ.setdefault("MAVLINK20", "1")
# The real ArduRover captures (copied from the project's shared fixtures, with their README); tests read
# this one path so that a clean clone tests against them without anything beside it.
os.environ.setdefault("ARDUROVER_FIXTURES", str(Path(__file__).resolve().parent / "fixtures" / "ardurover"))


def pytest_configure(config):
    """Compile the numba kernels once, before a test starts a simulator or companion process that would compile
    them itself while the test waits (cache=True keeps them)."""
    from companion.kernels import compile_kernels

    compile_kernels()


@pytest.fixture(scope="session")
def capture():
    """``capture(name)``: every MAVLink message of a captured tlog, in order, read once per session.

    Each message keeps pymavlink's ``_link`` (0 received from the vehicle, 3 sent by the GCS).
    """
    from pymavlink import mavutil

    cache: dict[str, list] = {}

    def read(name: str) -> list:
        if name not in cache:
            conn = mavutil.mavlink_connection(str(Path(os.environ["ARDUROVER_FIXTURES"], name)))
            msgs = []
            while (m := conn.recv_msg()) is not None:
                msgs.append(m)
            cache[name] = msgs
        return cache[name]

    return read
