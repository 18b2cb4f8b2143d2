import os
from pathlib import Path

import pytest

# pymavlink must see this before its first import anywhere in the test session (MAVLink 2 has AIS_VESSEL).
os.environ.setdefault("MAVLINK20", "1")
# The real ArduRover captures (copied from the project's shared fixtures, with their README); tests read
# this one path so that a clean clone tests against them without anything beside it.
os.environ.setdefault("ARDUROVER_FIXTURES", str(Path(__file__).resolve().parent / "fixtures" / "ardurover"))


def pytest_configure(config):
    """Compile the numba kernels (thrust allocation, vessel RK4, COLREGs search) once, before a test starts a simulator
    or companion process that would compile them itself while the test waits (cache=True keeps them)."""
    import numpy as np

    from companion.control.allocation import allocate
    from companion.vessel import VesselModel, load_vessel, rk4_many, rk4_step, state_derivative

    vc = load_vessel("cybership2")
    allocate(vc.actuator, vc.allocation, np.array([1.0, 0.2, 0.1]), np.zeros(len(vc.actuator)))
    model = VesselModel.from_config(vc)
    z = np.zeros(3)
    rk4_step(model, z, z, z, 0.05)
    state_derivative(model, z, z, z)
    rk4_many(model.coeffs[None], model.M_inv[None], z[None], z[None], z[None], z[None], 0.05)
    from companion.guidance.avoidance import redundant_cutoffs
    from companion.guidance.colregs import _alteration_search, _risk_screen  # compiled guidance kernels
    from companion.pilot import _least_ttc

    for side, astern in ((1, True), (-1, False)):
        _alteration_search(0.3, 0.0, 0.0, 0.0, 10.0, 3.0, -0.3, 0.0, 7.0, side, astern, 0.5, 1.5, 0.09, 11, 60.0, 3.0, 6)
    P, V, R = np.ones((2, 2)), np.zeros((2, 2)), np.ones(2)
    _risk_screen(P, V, R, 1.0, 0.0, 0.0, 0.1, 0.0, 60.0, 3.0, 0.05)
    _least_ttc(P, V, R, 1.0, 0.0, 0.0, 0.1, 0.0, 0.2, 0.0)
    redundant_cutoffs(np.zeros(2), np.zeros(2), 1.0, [], radial=frozenset(), horizon_s=25.0, margin_m=1.0,
                      max_speed_mps=0.5, stacked=(P, V, R))
    from companion.guidance.avoidance import avoid_cones  # the planar QP and the compiled cone QP
    from companion.obstacle import Obstacle

    near = Obstacle("w", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 1.0, 0.5)
    avoid_cones(np.array([0.3, 0.0]), np.zeros(2), 1.0, [near], sides={}, horizon_s=25.0, h_s=6.0, margin_m=0.3,
                max_speed_mps=0.5, backend="planar")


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
