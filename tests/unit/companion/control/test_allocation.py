"""Thrust allocation (eq. 6-7) against hand columns, brute force and an independent solver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear

import companion.control.allocation as allocation
from companion.actuators import Actuator, AllocationSettings, thruster_columns
from companion.control.allocation import allocate, allocation_cost
from companion.qp import QpResult
from companion.vessel import load_vessel

VESSEL = load_vessel("cybership2")
ACTS = VESSEL.actuator
SETTINGS = VESSEL.allocation
F_MAX = 2.0
AZ_MAX = math.radians(35.0)
STEP = math.radians(SETTINGS.max_azimuth_step_deg)


def hand_columns(actuators, azimuth_rad):
    """T(theta) of eq. 6 written out per actuator, independently of the module."""
    cols = []
    for a, th in zip(actuators, azimuth_rad):
        lx, ly = a.position_m
        if a.kind == "tunnel":
            cols.append([0.0, 1.0, lx])
        else:
            th = th if a.kind == "azimuth" else 0.0
            cols.append([math.cos(th), math.sin(th), lx * math.sin(th) - ly * math.cos(th)])
    return np.array(cols).T


def sample_attainable(rng, actuators=ACTS):
    f = np.array([rng.uniform(*a.force_range_n) for a in actuators])
    th = np.array([rng.uniform(*a.azimuth_range_rad) if a.rotatable else 0.0 for a in actuators])
    return hand_columns(actuators, th) @ f


def run_calls(tau, az, n, actuators=ACTS, settings=SETTINGS, **kw):
    """n consecutive calls on one tau, each warm-started from the previous azimuths."""
    results = []
    for _ in range(n):
        res = allocate(actuators, settings, tau, az, **kw)
        results.append(res)
        az = res.azimuth_rad
    return results


def assert_within_bounds(res, az_prev, actuators=ACTS, step=STEP):
    for i, a in enumerate(actuators):
        lo, hi = a.force_range_n
        assert lo <= res.force_n[i] <= hi
        if a.rotatable:
            alo, ahi = a.azimuth_range_rad
            assert alo <= res.azimuth_rad[i] <= ahi
            assert abs(res.azimuth_rad[i] - az_prev[i]) <= step + 1e-12
        else:
            assert res.azimuth_rad[i] == 0.0


def bounded_lsq_residual(actuators, azimuth_rad, tau):
    T = hand_columns(actuators, azimuth_rad)
    lo = [a.force_range_n[0] for a in actuators]
    hi = [a.force_range_n[1] for a in actuators]
    return float(np.linalg.norm(lsq_linear(T, tau, bounds=(lo, hi), method="bvls").fun))


def test_thruster_columns_match_the_hand_values_at_known_angles():
    az = np.radians([30.0, -35.0, 0.0])
    c30, s30 = math.sqrt(3) / 2, 0.5
    c35, s35 = math.cos(math.radians(35)), math.sin(math.radians(35))
    expected = np.array([
        [c30, c35, 0.0],
        [s30, -s35, 1.0],
        [-0.25 * s30 - 0.25 * c30, -0.25 * -s35 + 0.25 * c35, 1.0],
    ])
    np.testing.assert_allclose(thruster_columns(ACTS, az), expected, atol=1e-15)


def test_the_achieved_force_is_the_hand_computed_T_times_f_of_what_it_reports():
    rng = np.random.default_rng(1)
    az = np.zeros(3)
    for _ in range(20):
        tau = rng.uniform(-3.0, 3.0, 3)
        res = allocate(ACTS, SETTINGS, tau, az)
        np.testing.assert_allclose(res.tau_achieved, hand_columns(ACTS, res.azimuth_rad) @ res.force_n, atol=1e-13)
        np.testing.assert_allclose(res.residual, tau - res.tau_achieved, atol=1e-15)
        az = res.azimuth_rad


#: Calls per tau: 7 to cross the whole 70 deg azimuth range at 10 deg a call, then a few to
#: converge (a turn toward a better basin can take the whole range).
CALLS = 12


def test_random_attainable_tau_is_met_to_1e_6_after_a_few_warm_started_calls():
    # Azimuths carried from one tau to the next as the controller does.
    rng = np.random.default_rng(7)
    az = np.zeros(3)
    worst = 0.0
    for _ in range(80):
        tau = sample_attainable(rng)
        prev = az
        for res in run_calls(tau, az, CALLS):
            assert_within_bounds(res, prev)
            prev = res.azimuth_rad
        az = res.azimuth_rad
        assert res.status == "optimal"
        worst = max(worst, float(np.linalg.norm(res.residual)))
    assert worst < 1e-6


def test_warm_forces_meet_attainable_tau_as_well():
    rng = np.random.default_rng(8)
    az, f = np.zeros(3), np.zeros(3)
    for _ in range(40):
        tau = sample_attainable(rng)
        for _ in range(CALLS):
            res = allocate(ACTS, SETTINGS, tau, az, force_prev_n=f)
            az, f = res.azimuth_rad, res.force_n
        assert np.linalg.norm(res.residual) < 1e-6


def test_cost_is_no_worse_than_pseudo_inverse_and_clip():
    rng = np.random.default_rng(11)
    az = np.zeros(3)
    compared = 0
    for _ in range(60):
        tau = sample_attainable(rng)
        res = run_calls(tau, az, CALLS)[-1]
        az = res.azimuth_rad
        # Baseline at the same azimuths: least-norm forces, clipped to the ranges.
        T = hand_columns(ACTS, res.azimuth_rad)
        f_pinv = np.clip(np.linalg.pinv(T) @ tau, -F_MAX, F_MAX)
        base_residual = np.linalg.norm(tau - T @ f_pinv)
        assert np.linalg.norm(res.residual) <= base_residual + 1e-9
        if base_residual < 1e-9:   # both meet tau: compare the cost of eq. 7
            compared += 1
            ours = allocation_cost(ACTS, SETTINGS, res.force_n, res.azimuth_rad)
            base = allocation_cost(ACTS, SETTINGS, f_pinv, res.azimuth_rad)
            assert ours <= base + 1e-9
    assert compared >= 30


def test_cost_function_is_eq_7_by_hand():
    f = np.array([1.0, -2.0, 0.5])
    az = np.radians([10.0, -20.0, 0.0])
    expected = 1.0 + 2.0 ** 1.5 + 0.5 ** 1.5 + SETTINGS.azimuth_weight * (az[0] ** 2 + az[1] ** 2)
    assert allocation_cost(ACTS, SETTINGS, f, az) == pytest.approx(expected, rel=1e-14)


UNATTAINABLE = [(5.0, 0.0, 0.0), (0.0, 4.5, 0.0), (2.01, -1.0, 4.0), (0.07, 4.36, 1.54), (-4.2, 1.5, -1.0)]


@pytest.mark.parametrize("tau", UNATTAINABLE)
def test_unattainable_tau_leaves_the_least_residual_the_bounds_allow(tau):
    tau = np.array(tau)
    res = run_calls(tau, np.zeros(3), CALLS)[-1]
    ours = float(np.linalg.norm(res.residual))
    # Brute force: every 2.5 deg over both azimuths, bounded least squares over the forces.
    grid = np.radians(np.arange(-35.0, 35.01, 2.5))
    best = min(bounded_lsq_residual(ACTS, np.array([a, b, 0.0]), tau) for a in grid for b in grid)
    # The slack costs w |s|^2 + rho |s|_1 and is traded against J <= J_max = 3 * 2^1.5 +
    # Q * 2 * (35 deg)^2 < 9.3. Against the least residual s_LS, optimality gives
    # w (|s|^2 - |s_LS|^2) <= rho sqrt(3) d + J_max with d = |s - s_LS| and, locally,
    # |s|^2 - |s_LS|^2 >= d^2; so d <= (rho sqrt 3 + sqrt(3 rho^2 + 4 w J_max)) / 2w and
    # |s| - |s_LS| <= (rho sqrt(3) d + J_max) / (2 w |s_LS|): ~3e-4 N here.
    w, j_max = SETTINGS.slack_weight, 9.3
    rho = w * allocation.SLACK_KNEE_N
    d = (rho * math.sqrt(3) + math.sqrt(3 * rho**2 + 4 * w * j_max)) / (2 * w)
    tol = (rho * math.sqrt(3) * d + j_max) / (2 * w * best) + 1e-9
    assert best > 0.5                      # really unattainable
    assert ours <= best + tol              # at least as good as the brute force
    # ...and honest: no forces at its own azimuths could do better than what it reports.
    assert ours >= bounded_lsq_residual(ACTS, res.azimuth_rad, tau) - 1e-9
    assert ours <= bounded_lsq_residual(ACTS, res.azimuth_rad, tau) + tol


def test_azimuths_move_at_most_the_step_limit_per_call_and_bounds_always_hold():
    rng = np.random.default_rng(3)
    az = np.zeros(3)
    turned = 0.0
    for _ in range(300):
        tau = rng.uniform(-5.0, 5.0, 3)          # attainable and not
        res = allocate(ACTS, SETTINGS, tau, az)
        assert_within_bounds(res, az)
        turned = max(turned, float(np.max(np.abs(res.azimuth_rad - az))))
        az = res.azimuth_rad
    assert turned == pytest.approx(STEP, abs=1e-12)   # the limit is reached, not just respected


def test_a_smaller_step_limit_is_respected():
    settings = AllocationSettings(max_azimuth_step_deg=2.0)
    tau = np.array([0.0, 3.5, 0.5])
    az = np.zeros(3)
    for res in run_calls(tau, az, 10, settings=settings):
        assert_within_bounds(res, az, step=math.radians(2.0))
        az = res.azimuth_rad


def test_daqp_and_quadprog_give_the_same_allocation():
    rng = np.random.default_rng(5)
    for _ in range(10):
        tau = rng.uniform(-3.0, 3.0, 3)
        az0 = np.radians(np.r_[rng.uniform(-35, 35, 2), 0.0])
        a = allocate(ACTS, SETTINGS, tau, az0, backend="daqp")
        b = allocate(ACTS, SETTINGS, tau, az0, backend="quadprog")
        np.testing.assert_allclose(a.force_n, b.force_n, atol=1e-5)
        np.testing.assert_allclose(a.azimuth_rad, b.azimuth_rad, atol=1e-5)


def test_a_failed_qp_returns_the_previous_azimuths_and_clipped_least_squares_forces(monkeypatch):
    def broken(H, g, A, lo, hi, backend="daqp"):
        return QpResult(np.full(g.shape[0], np.nan), "infeasible", 1.0, backend)

    monkeypatch.setattr(allocation, "solve_qp", broken)
    az = np.radians([5.0, -5.0, 0.0])
    tau = np.array([6.0, 0.3, -0.2])
    res = allocate(ACTS, SETTINGS, tau, az)
    assert res.status == "infeasible"
    np.testing.assert_array_equal(res.azimuth_rad, az)
    assert_within_bounds(res, az)
    T = hand_columns(ACTS, az)
    np.testing.assert_allclose(res.residual, tau - T @ res.force_n, atol=1e-14)
    # Surge is saturated by both azimuths; the others correct the rest by least squares.
    assert res.force_n[0] == res.force_n[1] == F_MAX


def test_non_finite_tau_gives_zero_forces_and_a_failed_status():
    res = allocate(ACTS, SETTINGS, np.array([np.nan, 0.0, 0.0]), np.zeros(3))
    assert res.status == "failed"
    np.testing.assert_array_equal(res.force_n, np.zeros(3))


def test_another_hull_is_a_config_change():
    # Tunnel first, then an azimuth, then two fixed stern thrusters, one-directional.
    acts = (
        Actuator(name="bow", kind="tunnel", position_m=(0.8, 0.0), force_range_n=(-1.0, 1.0)),
        Actuator(name="pod", kind="azimuth", position_m=(-0.6, 0.0), force_range_n=(-3.0, 3.0),
                 azimuth_range_deg=(-60.0, 60.0), force_weight=2.0),
        Actuator(name="port", kind="fixed", position_m=(-0.7, -0.3), force_range_n=(0.0, 4.0)),
        Actuator(name="stbd", kind="fixed", position_m=(-0.7, 0.3), force_range_n=(0.0, 4.0)),
    )
    settings = AllocationSettings(max_azimuth_step_deg=15.0)
    rng = np.random.default_rng(2)
    az = np.zeros(4)
    for _ in range(30):
        tau = sample_attainable(rng, acts)
        prev = az
        for res in run_calls(tau, az, 10, actuators=acts, settings=settings):
            assert_within_bounds(res, prev, acts, step=math.radians(15.0))
            prev = res.azimuth_rad
        az = res.azimuth_rad
        np.testing.assert_allclose(res.tau_achieved, hand_columns(acts, res.azimuth_rad) @ res.force_n, atol=1e-12)
        assert np.linalg.norm(res.residual) < 1e-6


def test_inputs_are_not_mutated():
    tau = np.array([1.0, 0.5, 0.2])
    az = np.radians([3.0, -4.0, 0.0])
    tau0, az0 = tau.copy(), az.copy()
    allocate(ACTS, SETTINGS, tau, az)
    np.testing.assert_array_equal(tau, tau0)
    np.testing.assert_array_equal(az, az0)


def test_an_azimuth_outside_its_range_is_walked_back_one_step_a_call():
    az = np.radians([50.0, -35.0, 0.0])
    res = allocate(ACTS, SETTINGS, np.array([1.0, 0.0, 0.0]), az)
    assert res.azimuth_rad[0] == pytest.approx(math.radians(40.0), abs=1e-12)
    res = allocate(ACTS, SETTINGS, np.array([1.0, 0.0, 0.0]), res.azimuth_rad)
    assert res.azimuth_rad[0] <= AZ_MAX
