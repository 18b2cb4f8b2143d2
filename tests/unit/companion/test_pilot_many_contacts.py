"""With many contacts the pilot screens them on arrays (companion.pilot, colregs.assess,
avoidance.avoid_cones); the step's output must be what the contact-by-contact code gives.

Each scene is stepped twice with the screening on and twice with it off (thresholds raised past
the contact count), from the same memory, and every output is compared: discrete ones exactly,
velocities and forces to 1e-9 (a QP without the screened-out rows may round differently).
"""

import math

import numpy as np
import pytest

from companion import pilot
from companion.guidance import avoidance, colregs
from companion.obstacle import Obstacle
from companion.pilot import PilotMemory, PilotParams, pilot_step
from companion.settings import load_settings
from companion.vessel import load_vessel


@pytest.fixture(scope="module")
def params():
    return PilotParams.build(load_settings(), load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)


def _scene(rng, k):
    obs = []
    for i in range(k):
        r = rng.uniform(9.0, 70.0)
        a = rng.uniform(-math.pi, math.pi)
        speed = rng.choice([0.0, 0.02, rng.uniform(0.1, 1.2)])
        c = rng.uniform(-math.pi, math.pi)
        obs.append(Obstacle(f"mmsi:{300000000 + i}", np.array([r * math.cos(a), r * math.sin(a)]),
                            np.array([speed * math.cos(c), speed * math.sin(c)]), rng.uniform(3.0, 6.0), 2.0))
    return obs


def _steps(params, obs, n=3):
    mem, outs = PilotMemory(), []
    eta, nu, goal = np.array([0.0, 0.0, 0.2]), np.array([0.35, 0.0, 0.0]), np.array([80.0, 10.0])
    for i in range(n):
        out, mem = pilot_step(params, mem, eta, nu, obs, goal, 0.1 * i)
        outs.append((out, mem))
    return outs


def _scalar(monkeypatch):
    monkeypatch.setattr(pilot, "VECTOR_MIN_CONTACTS", 10**9)
    monkeypatch.setattr(pilot, "SCREEN_MIN_CONTACTS", 10**9)
    monkeypatch.setattr(colregs, "_VECTOR_MIN_CONTACTS", 10**9)
    monkeypatch.setattr(avoidance, "VECTOR_MIN_CONTACTS", 10**9)


def _same(a, b):
    assert (a.mode, a.nearest_id, a.roles, a.rules, a.unavoidable, a.messages) == (
        b.mode, b.nearest_id, b.roles, b.rules, b.unavoidable, b.messages)
    assert a.nearest_separation_m == b.nearest_separation_m and a.time_to_contact_s == b.time_to_contact_s
    for f in ("desired_vel_ned_mps", "target_vel_ned_mps", "chosen_vel_ned_mps", "eta_ref", "tau_body"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), atol=1e-9, rtol=0)
    if a.avoidance is not None:
        assert (a.avoidance.status, a.avoidance.fallback, a.avoidance.active_constraints) == (
            b.avoidance.status, b.avoidance.fallback, b.avoidance.active_constraints)


def test_that_screening_many_contacts_changes_no_output(params, monkeypatch):
    rng = np.random.default_rng(3)
    scenes = [_scene(rng, int(k)) for k in rng.integers(12, 220, 14)]
    fast = [_steps(params, obs) for obs in scenes]
    screened = sum(int(avoidance.redundant_cutoffs(np.array([0.35, 0.07]), np.zeros(2), 3.5, obs, radial=frozenset(),
                                                   horizon_s=params.band_time_s, margin_m=1.0,
                                                   max_speed_mps=0.55).sum()) for obs in scenes)
    _scalar(monkeypatch)
    slow = [_steps(params, obs) for obs in scenes]
    modes, roled = set(), 0
    for f_steps, s_steps in zip(fast, slow):
        for (fo, fm), (so, sm) in zip(f_steps, s_steps):
            _same(fo, so)
            assert dict(fm.sides) == dict(sm.sides) and dict(fm.colregs.contacts) == dict(sm.colregs.contacts)
            modes.add(fo.mode)
            roled += sum(r != "none" for r in fo.roles.values())
    assert screened > 100 and roled > 5 and {"colregs", "emergency"} & modes  # the screens did cut, and roles were given
