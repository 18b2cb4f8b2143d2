import math

import numpy as np
import pytest

from companion.control.allocation import AllocationResult, Allocator
from companion.control.feedback_linearization import ControlSettings, pd_feedback_linearization
from companion.control.pd_allocation import pd_allocate
from companion.vessel import VesselModel, load_vessel

VESSEL = load_vessel("cybership2")
MODEL = VesselModel.from_config(VESSEL)
FIELDS = ("force_n", "azimuth_rad", "tau_achieved", "residual", "status", "iterations", "multiplier", "sign_pattern")


def _bits(value):
    return np.asarray(value).tobytes() if isinstance(value, np.ndarray) else value


def _two_calls(allocator, eta, nu, eta_ref, omega, settings, az_prev, warm):
    tau, tau_unsat = pd_feedback_linearization(MODEL, eta, nu, eta_ref, omega, settings)
    return tau, tau_unsat, allocator.allocate(tau, az_prev, warm=warm)


def _same(a, b):
    """(tau, tau_unsat, AllocationResult) pairs equal to the bit (solve_us aside: a time)."""
    assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
    for f in FIELDS:
        assert _bits(getattr(a[2], f)) == _bits(getattr(b[2], f)), f


def test_that_the_one_call_gives_the_pd_law_and_the_allocation_to_the_bit_along_warm_started_chains():
    rng = np.random.default_rng(14)
    allocator = Allocator(VESSEL.actuator, VESSEL.allocation)
    settings = ControlSettings()
    saturated = failed = 0
    for chain in range(60):
        eta, nu = rng.normal(0.0, [5.0, 5.0, 2.0]), rng.normal(0.0, [0.3, 0.1, 0.1])
        az_a = az_b = np.zeros(len(VESSEL.actuator))
        warm_a = warm_b = None
        for _ in range(25):
            eta_ref = eta + rng.normal(0.0, [2.0, 2.0, 1.5]) * (10.0 if chain % 5 == 0 else 1.0)
            omega = rng.choice([0.8, 4.0])
            if chain % 7 == 3:    # signed zeros in the state
                eta, nu = np.where(rng.random(3) < 0.5, -0.0, eta), np.where(rng.random(3) < 0.5, -0.0, nu)
            a = pd_allocate(MODEL, eta, nu, eta_ref, omega, settings, allocator, az_a, warm=warm_a)
            b = _two_calls(allocator, eta, nu, eta_ref, omega, settings, az_b, warm_b)
            _same(a, b)
            saturated += bool(np.any(a[0] != a[1]))
            failed += a[2].status != "optimal"
            (az_a, warm_a), (az_b, warm_b) = (a[2].azimuth_rad, a[2]), (b[2].azimuth_rad, b[2])
            eta = eta + rng.normal(0.0, [0.05, 0.05, 0.02])
    assert saturated > 100    # the saturated law and tau out of reach (least-squares allocations) were exercised


def test_that_non_finite_states_fail_or_raise_as_the_two_calls_do():
    allocator = Allocator(VESSEL.actuator, VESSEL.allocation)
    s, z = ControlSettings(), np.zeros(3)
    nan = np.array([math.nan, 0.0, 0.0])
    a = pd_allocate(MODEL, z, nan, z, 0.8, s, allocator, np.zeros(3))
    b = _two_calls(allocator, z, nan, z, 0.8, s, np.zeros(3), None)
    assert a[2].status == b[2].status == "failed"
    _same(a, b)
    inf = np.array([0.0, 0.0, math.inf])
    with pytest.raises(ValueError):
        pd_feedback_linearization(MODEL, inf, z, z, 0.8, s)
    with pytest.raises(ValueError):
        pd_allocate(MODEL, inf, z, z, 0.8, s, allocator, np.zeros(3))
    with pytest.raises(ValueError, match=r"azimuth_prev_rad must be \(3,\)"):
        pd_allocate(MODEL, z, z, z, 0.8, s, allocator, np.zeros(2))


def test_that_another_allocator_is_called_with_the_pd_laws_saturated_tau():
    seen = []

    class Recording:
        def allocate(self, tau, az_prev, warm=None):
            seen.append((tau.copy(), az_prev, warm))
            return AllocationResult(np.zeros(3), np.zeros(3), np.zeros(3), tau.copy(), "optimal", 0, 0.0)

    tau, tau_unsat, out = pd_allocate(MODEL, np.zeros(3), np.zeros(3), np.array([50.0, 0.0, 0.0]), 4.0,
                                      ControlSettings(), Recording(), np.zeros(3))
    assert tau.tolist() == [2.0, 0.0, 0.0] and tau_unsat[0] > 2.0
    assert seen[0][0].tolist() == tau.tolist() and out.residual.tolist() == tau.tolist()


@pytest.mark.skipif(not __import__("companion.exact_hypot").exact_hypot.EXACT,
                    reason="this interpreter's math.hypot is not CPython 3.11's")
def test_that_the_call_with_the_via_point_is_via_point_then_pd_allocate_to_the_bit():
    from companion.control.feedback_linearization import via_point
    from companion.control.pd_allocation import pd_allocate_via

    rng = np.random.default_rng(1414)
    allocator = Allocator(VESSEL.actuator, VESSEL.allocation)
    settings = ControlSettings()
    held = turned = 0
    az, warm = np.zeros(len(VESSEL.actuator)), None
    for case in range(3000):
        eta, nu = rng.normal(0.0, [20.0, 20.0, 2.0]), rng.normal(0.0, [0.3, 0.1, 0.1])
        lead, hold = float(rng.uniform(0.1, 3.0)), float(rng.choice([0.0, 0.02, rng.uniform(0.0, 0.5)]))
        if case % 3 == 0:      # on the hold radius to rounding: |lead V| within a few ulps of hold
            a = rng.uniform(-math.pi, math.pi)
            s = hold / lead * (1.0 + rng.integers(-3, 4) * 2.0 ** -52)
            V = np.array([s * math.cos(a), s * math.sin(a)])
        elif case % 3 == 1:    # where libm's hypot and CPython's round apart, the hold radius between them
            lead = 1.0
            while True:
                V = rng.uniform(-0.05, 0.05, 2)
                h_py, h_libm = math.hypot(V[0], V[1]), float(np.hypot(V[0], V[1]))
                if h_py != h_libm:
                    break
            hold = max(h_py, h_libm)
        else:
            V = rng.normal(0.0, 0.3, 2) * (0.0 if case % 11 == 0 else 1.0)
        omega = float(rng.choice([0.8, 4.0]))
        want_ref = via_point(eta, V, lead, hold)
        want = pd_allocate(MODEL, eta, nu, want_ref, omega, settings, allocator, az, warm=warm)
        got_ref, *got = pd_allocate_via(MODEL, eta, nu, V, lead, hold, omega, settings, allocator, az, warm=warm)
        assert got_ref.tobytes() == want_ref.tobytes(), (eta, V, lead, hold)
        _same(tuple(got), want)
        held += bool(got_ref[2] == eta[2])
        turned += bool(got_ref[2] != eta[2])
        az, warm = want[2].azimuth_rad, want[2]
    assert held > 300 and turned > 300
