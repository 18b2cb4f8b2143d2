"""Thrust allocation (eq. 6-7) against hand columns, a brute-force grid over the azimuths and the previous SQP."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from companion.actuators import Actuator, AllocationSettings, thruster_columns
from companion.control import allocation_sqp
from companion.control.allocation import Allocator, allocate, allocation_cost, standin_cost
from companion.vessel import load_vessel

VESSEL = load_vessel("cybership2")
ACTS = VESSEL.actuator
SETTINGS = VESSEL.allocation
F_MAX = 2.0
AZ_MAX = math.radians(35.0)
STEP = math.radians(SETTINGS.max_azimuth_step_deg)
#: A turn limit as wide as the range: from zero azimuths every call reaches the whole box.
WIDE = replace(SETTINGS, max_azimuth_step_deg=35.0)
#: f_ref of the stand-in for Cybership II (module doc): 1/8 of 2 N.
F_REF = 0.25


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


def grid_columns(t1, t2):
    """T(theta) for Cybership II at arrays of azimuth pairs, (..., 3, 3), by hand."""
    T = np.zeros(t1.shape + (3, 3))
    T[..., 0, 0], T[..., 1, 0], T[..., 2, 0] = np.cos(t1), np.sin(t1), -0.25 * np.sin(t1) - 0.25 * np.cos(t1)
    T[..., 0, 1], T[..., 1, 1], T[..., 2, 1] = np.cos(t2), np.sin(t2), -0.25 * np.sin(t2) + 0.25 * np.cos(t2)
    T[..., 1, 2], T[..., 2, 2] = 1.0, 1.0
    return T


def grid_cost(tau, t1, t2, paper):
    """Cost at each azimuth pair of the only forces that meet tau there (T is 3x3), inf where they
    leave their range. paper: sum |f|^1.5 + theta'theta; else the stand-in, written out."""
    f = np.linalg.solve(grid_columns(t1, t2), np.broadcast_to(tau, t1.shape + (3,))[..., None])[..., 0]
    J = np.sum(np.abs(f) ** 1.5, axis=-1)
    if paper:
        J = J + t1 ** 2 + t2 ** 2
    else:
        J = J + 2.0 * (1 - np.cos(t1)) * np.abs(f[..., 0]) / F_REF + 2.0 * (1 - np.cos(t2)) * np.abs(f[..., 1]) / F_REF
    return np.where(np.all(np.abs(f) <= F_MAX + 1e-12, axis=-1), J, np.inf)


def brute_force(tau, paper=False):
    """Least cost over the azimuth box: a 0.5 deg grid, then five 10x zooms around its 8 best cells."""
    g = np.linspace(-AZ_MAX, AZ_MAX, 141)
    J = grid_cost(tau, *np.meshgrid(g, g, indexing="ij"), paper)
    best = np.inf
    for k in np.argsort(J, axis=None)[:8]:
        i, j = np.unravel_index(k, J.shape)
        if not np.isfinite(J[i, j]):
            break
        c1, c2, h = g[i], g[j], g[1] - g[0]
        for _ in range(6):
            l1 = np.clip(np.linspace(c1 - h, c1 + h, 21), -AZ_MAX, AZ_MAX)
            l2 = np.clip(np.linspace(c2 - h, c2 + h, 21), -AZ_MAX, AZ_MAX)
            Jl = grid_cost(tau, *np.meshgrid(l1, l2, indexing="ij"), paper)
            m = np.unravel_index(np.argmin(Jl), Jl.shape)
            c1, c2, h, b = l1[m[0]], l2[m[1]], h / 10, Jl[m]
        best = min(best, b)
    return best


def bounded_lsq_residual(actuators, azimuth_rad, tau):
    T = hand_columns(actuators, azimuth_rad)
    lo = [a.force_range_n[0] for a in actuators]
    hi = [a.force_range_n[1] for a in actuators]
    return float(np.linalg.norm(lsq_linear(T, tau, bounds=(lo, hi), method="bvls").fun))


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


#: A grid of tau over the attainable box and beyond it (N, N, N m).
TAU_GRID = [np.array([x, y, n]) for x in (-1.5, -0.5, 0.5, 1.5) for y in (-1.0, 0.0, 1.0) for n in (-1.0, 0.0, 0.8)]


def test_thruster_columns_match_the_hand_values_at_known_angles():
    az = np.radians([30.0, -35.0, 0.0])
    np.testing.assert_allclose(thruster_columns(ACTS, az), hand_columns(ACTS, az), atol=1e-15)
    c30, s30 = math.sqrt(3) / 2, 0.5
    assert thruster_columns(ACTS, az)[2, 0] == pytest.approx(-0.25 * s30 - 0.25 * c30, abs=1e-15)


def test_the_achieved_force_is_the_hand_computed_T_times_f_of_what_it_reports():
    rng = np.random.default_rng(1)
    az = np.zeros(3)
    for _ in range(20):
        tau = rng.uniform(-3.0, 3.0, 3)
        res = allocate(ACTS, SETTINGS, tau, az)
        np.testing.assert_allclose(res.tau_achieved, hand_columns(ACTS, res.azimuth_rad) @ res.force_n, atol=1e-13)
        np.testing.assert_allclose(res.residual, tau - res.tau_achieved, atol=1e-15)
        az = res.azimuth_rad


def test_it_is_the_global_optimum_of_its_cost_against_a_brute_force_grid_and_meets_tau():
    attainable = 0
    for tau in TAU_GRID:
        best = brute_force(tau)
        res = allocate(ACTS, WIDE, tau, np.zeros(3))
        assert res.status == "optimal"
        assert_within_bounds(res, np.zeros(3), step=AZ_MAX)
        if not np.isfinite(best):
            continue
        attainable += 1
        assert np.linalg.norm(res.residual) < 1e-9
        ours = standin_cost(ACTS, WIDE, res.force_n, res.azimuth_rad)
        assert ours <= best + 1e-6               # no point of the grid does better
        assert ours >= best - 1e-4               # ...and it agrees with it to the grid's resolution
    assert attainable >= 30


def test_a_warm_start_from_any_previous_result_is_still_the_global_optimum_and_the_cold_answer():
    """The pilot starts each call from its last call's multiplier and sign pattern. From a start that is near
    (the previous tau of a sweep), far (another corner of the grid) or out of reach (an unattainable tau's
    least-squares multiplier), the answer is the brute-force grid's optimum and the cold start's, to 1e-9."""
    rng = np.random.default_rng(12)
    allocator = Allocator(ACTS, WIDE)
    far = allocator.allocate(np.array([3.0, -2.5, 1.5]), np.zeros(3))      # out of reach: least squares
    assert np.linalg.norm(far.residual) > 0.1 and far.sign_pattern >= 0
    previous = None
    steps_cold = steps_warm = 0
    for k, tau in enumerate(TAU_GRID):
        cold = allocator.allocate(tau, np.zeros(3))
        starts = [previous, far, allocator.allocate(TAU_GRID[rng.integers(len(TAU_GRID))], np.zeros(3))]
        for warm in starts:
            res = allocator.allocate(tau, np.zeros(3), warm=warm)
            assert res.status == "optimal"
            assert_within_bounds(res, np.zeros(3), step=AZ_MAX)
            J_cold = standin_cost(ACTS, WIDE, cold.force_n, cold.azimuth_rad)
            J = standin_cost(ACTS, WIDE, res.force_n, res.azimuth_rad)
            assert abs(J - J_cold) <= 1e-9 * max(1.0, J_cold)
            np.testing.assert_allclose(res.residual, cold.residual, atol=1e-9)
            if k % 6 == 0 and np.linalg.norm(cold.residual) < 1e-9:      # a third of them against the grid
                assert J <= brute_force(tau) + 1e-6
        previous = cold
    # on a slowly varying tau (the pilot's), the previous call's start saves Newton steps
    tau, az, warm = np.array([0.5, 0.1, 0.05]), np.zeros(3), None
    for _ in range(200):
        tau = tau + rng.normal(0.0, 0.01, 3)
        cold = allocator.allocate(tau, az)
        warm = allocator.allocate(tau, az, warm=warm)
        np.testing.assert_allclose(warm.force_n, cold.force_n, atol=1e-9)
        np.testing.assert_allclose(warm.azimuth_rad, cold.azimuth_rad, atol=1e-9)
        steps_cold, steps_warm = steps_cold + cold.iterations, steps_warm + warm.iterations
        az = cold.azimuth_rad
    assert steps_warm < 0.8 * steps_cold


def test_a_warm_start_that_is_not_finite_or_has_no_pattern_is_a_cold_start():
    allocator = Allocator(ACTS, SETTINGS)
    tau = np.array([0.8, -0.2, 0.1])
    cold = allocator.allocate(tau, np.zeros(3))
    failed = allocator.allocate(np.array([np.nan, 0.0, 0.0]), np.zeros(3))
    assert failed.sign_pattern == -1
    bad = replace(cold, multiplier=np.array([np.inf, 0.0, 0.0]))
    for warm in (failed, bad):
        res = allocator.allocate(tau, np.zeros(3), warm=warm)
        assert res.force_n.tobytes() == cold.force_n.tobytes() and res.iterations == cold.iterations


def test_the_stand_in_is_convex_along_segments_of_force_vectors():
    # 2 q (1 - cos theta) |f| / f_ref = 2 q (|F| - F_x) / f_ref for f > 0: midpoint convexity.
    rng = np.random.default_rng(4)
    h = lambda F: 2.0 * (np.hypot(F[0], F[1]) - F[0]) / F_REF  # noqa: E731
    for _ in range(200):
        a, b = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        assert h((a + b) / 2) <= (h(a) + h(b)) / 2 + 1e-12
    # and it is theta^2 to within theta^4 / 12 at the reference load
    th = math.radians(30.0)
    F = F_REF * np.array([math.cos(th), math.sin(th)])
    assert h(F) == pytest.approx(th ** 2, rel=th ** 2 / 12 + 1e-3)


def test_the_paper_cost_excess_of_the_stand_in_is_small_on_average():
    # How far the paper's J of this allocation is above J's own brute-force optimum (module doc).
    rng = np.random.default_rng(3)
    excess = []
    for _ in range(20):
        th = rng.uniform(-AZ_MAX, AZ_MAX, 2)
        tau = grid_columns(th[:1], th[1:])[0] @ rng.uniform(-2, 2, 3)
        res = allocate(ACTS, WIDE, tau, np.zeros(3))
        best = brute_force(tau, paper=True)
        ours = allocation_cost(ACTS, WIDE, res.force_n, res.azimuth_rad)
        assert ours >= best - 1e-6               # the brute force is J's optimum: nobody beats it
        excess.append((ours - best) / best)
    assert np.mean(excess) < 0.06
    assert np.max(excess) < 0.35


def test_it_is_never_worse_in_its_cost_than_the_previous_sqp_and_meets_tau_as_well():
    sqp_settings = replace(SETTINGS, slack_weight=1.0e6)
    compared = 0
    for tau in TAU_GRID:
        az = np.zeros(3)
        for _ in range(12):                       # warm-started calls, as the SQP needs
            old = allocation_sqp.allocate(ACTS, sqp_settings, tau, az)
            az = old.azimuth_rad
        new = allocate(ACTS, WIDE, tau, np.zeros(3))
        if np.linalg.norm(old.residual) < 1e-9:
            compared += 1
            assert np.linalg.norm(new.residual) < 1e-9
            assert standin_cost(ACTS, WIDE, new.force_n, new.azimuth_rad) <= \
                standin_cost(ACTS, WIDE, old.force_n, old.azimuth_rad) + 1e-9
    assert compared >= 30


UNATTAINABLE = [(5.0, 0.0, 0.0), (0.0, 4.5, 0.0), (2.01, -1.0, 4.0), (0.07, 4.36, 1.54), (-4.2, 1.5, -1.0)]


@pytest.mark.parametrize("tau", UNATTAINABLE)
def test_unattainable_tau_leaves_the_least_residual_the_bounds_allow(tau):
    tau = np.array(tau)
    res = allocate(ACTS, WIDE, tau, np.zeros(3))
    ours = float(np.linalg.norm(res.residual))
    # Brute force: every 2.5 deg over both azimuths, bounded least squares over the forces.
    grid = np.radians(np.arange(-35.0, 35.01, 2.5))
    best = min(bounded_lsq_residual(ACTS, np.array([a, b, 0.0]), tau) for a in grid for b in grid)
    # The slack costs w |e|^2 against J <= J_max = 3 * 2^1.5 + 2 * 2 q (1 - cos 35 deg) * 2 / f_ref
    # < 16.5. Against the least residual e_LS, optimality gives w (|e|^2 - |e_LS|^2) <= J_max,
    # so |e| - |e_LS| <= J_max / (2 w |e_LS|).
    tol = 16.5 / (2 * WIDE.slack_weight * best)
    assert best > 0.5                      # really unattainable
    assert res.status == "optimal"
    assert ours <= best + tol              # at least as good as the brute force
    # ...and honest: no forces at its own azimuths could do better than what it reports.
    assert ours >= bounded_lsq_residual(ACTS, res.azimuth_rad, tau) - 1e-9


def test_azimuths_move_at_most_the_step_limit_per_call_and_bounds_always_hold():
    rng = np.random.default_rng(3)
    az = np.zeros(3)
    turned = 0.0
    for _ in range(300):
        tau = rng.uniform(-5.0, 5.0, 3)          # attainable and not
        res = allocate(ACTS, SETTINGS, tau, az)
        assert res.status == "optimal"
        assert_within_bounds(res, az)
        turned = max(turned, float(np.max(np.abs(res.azimuth_rad - az))))
        az = res.azimuth_rad
    assert turned == pytest.approx(STEP, abs=1e-12)   # the limit is reached, not just respected


def test_a_smaller_step_limit_is_respected():
    settings = AllocationSettings(max_azimuth_step_deg=2.0)
    tau = np.array([0.0, 3.5, 0.5])
    az = np.zeros(3)
    for _ in range(10):
        res = allocate(ACTS, settings, tau, az)
        assert_within_bounds(res, az, step=math.radians(2.0))
        az = res.azimuth_rad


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
    settings = AllocationSettings(max_azimuth_step_deg=60.0)
    rng = np.random.default_rng(2)
    for _ in range(30):
        f = np.array([rng.uniform(*a.force_range_n) for a in acts])
        th = np.array([rng.uniform(*a.azimuth_range_rad) if a.rotatable else 0.0 for a in acts])
        tau = hand_columns(acts, th) @ f
        res = allocate(acts, settings, tau, np.zeros(4))
        assert_within_bounds(res, np.zeros(4), acts, step=math.radians(60.0))
        np.testing.assert_allclose(res.tau_achieved, hand_columns(acts, res.azimuth_rad) @ res.force_n, atol=1e-12)
        assert np.linalg.norm(res.residual) < 1e-9
        # no worse than the sampled forces, which meet tau too (the stand-in's cost)
        assert standin_cost(acts, settings, res.force_n, res.azimuth_rad) <= standin_cost(acts, settings, f, th) + 1e-9


def test_a_range_of_180_deg_or_more_is_refused_with_the_actuator_named():
    wide = Actuator(name="pod", kind="azimuth", position_m=(-0.6, 0.0), force_range_n=(-3.0, 3.0),
                    azimuth_range_deg=(-90.0, 90.0))
    with pytest.raises(ValueError, match="pod"):
        Allocator((wide,), SETTINGS)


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


@pytest.mark.parametrize("hull", ["cybership2", "other"])
def test_the_packed_constants_unpack_to_the_kernels_own(hull):
    """Allocator packs the kernel's 21 constants into two arrays (fewer arguments to type-check per call);
    the compiled unpacking gives back every one of them, same shape, same values, bit for bit."""
    from companion.control.allocation import _unpack
    if hull == "cybership2":
        alloc = Allocator(ACTS, SETTINGS)
    else:   # azimuths not first, a tunnel and fixed thrusters: the unpacking's offsets and index split
        acts = (Actuator(name="bow", kind="tunnel", position_m=(0.8, 0.0), force_range_n=(-1.0, 1.0)),
                Actuator(name="pod", kind="azimuth", position_m=(-0.6, 0.0), force_range_n=(-3.0, 3.0),
                         azimuth_range_deg=(-60.0, 60.0), force_weight=2.0),
                Actuator(name="port", kind="fixed", position_m=(-0.7, -0.3), force_range_n=(0.0, 4.0)))
        alloc = Allocator(acts, AllocationSettings(max_azimuth_step_deg=20.0, slack_weight=50.0))
    unpacked = _unpack(*alloc._packed)
    assert len(unpacked) == len(alloc._kernel_args) == 21
    for got, want in zip(unpacked, alloc._kernel_args):
        assert np.shape(got) == np.shape(want) and np.array_equal(got, want)
        assert np.asarray(got).dtype == np.asarray(want).dtype
