import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from companion.vessel import (VesselModel, coriolis_matrix, damping_matrix, load_vessel, mass_matrix, rk4_step,
                              rotation, state_derivative, wrap_pi)

H = load_vessel("cybership2").hydrodynamics
MODEL = VesselModel.from_hydro(H)
rng = np.random.default_rng(7)


def test_that_the_mass_matrix_matches_table_1_by_hand():
    # m - X_udot = 25.8; m - Y_vdot = 33.8; m x_g - Y_rdot = 23.8 * 0.046 = 1.0948; I_z - N_rdot = 2.76
    assert np.allclose(mass_matrix(H), [[25.8, 0, 0], [0, 33.8, 1.0948], [0, 1.0948, 2.76]])
    assert np.all(np.linalg.eigvalsh(mass_matrix(H)) > 0)


def test_that_coriolis_is_skew_symmetric_and_does_no_work():
    for _ in range(100):
        nu = rng.uniform(-1, 1, 3)
        C = coriolis_matrix(H, nu)
        assert np.allclose(C, -C.T)
        assert abs(nu @ C @ nu) < 1e-12


def test_that_coriolis_entries_match_the_paper_by_hand():
    C = coriolis_matrix(H, np.array([0.5, 0.1, 0.2]))
    assert C[0, 2] == pytest.approx(-(33.8 * 0.1) - 1.0948 * 0.2)
    assert C[1, 2] == pytest.approx(25.8 * 0.5)


def test_that_damping_dissipates_in_pure_surge_and_pure_sway():
    for s in np.linspace(-1, 1, 21):
        for nu in (np.array([s, 0, 0]), np.array([0, s, 0])):
            assert nu @ damping_matrix(H, nu) @ nu >= 0.0


def test_that_table_1_leaves_combined_sway_and_yaw_without_dissipation():
    # A finding, not a wish: N_r = N_|r|r = 0 in Table 1, so nu' D nu = ... + (d23 + d32) v r can go negative.
    nu = np.array([0.0, 0.01, 1.0])
    assert nu @ damping_matrix(H, nu) @ nu < 0.0


def test_that_kinetic_energy_changes_only_by_the_damping_power():
    nu = np.array([0.4, 0.1, 0.0])
    eta = np.zeros(3)
    dt = 1e-3
    E0 = 0.5 * nu @ MODEL.M @ nu
    _, nu1 = rk4_step(MODEL, eta, nu, np.zeros(3), dt)
    E1 = 0.5 * nu1 @ MODEL.M @ nu1
    assert (E1 - E0) / dt == pytest.approx(-(nu @ damping_matrix(H, nu) @ nu), rel=1e-2)


def test_that_rotation_is_orthonormal_and_heading_is_clockwise_from_north():
    for psi in rng.uniform(-4, 4, 10):
        R = rotation(psi)
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    # heading 90 deg: body forward is east
    assert np.allclose(rotation(math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_that_rk4_agrees_with_an_adaptive_reference_integrator():
    tau = np.array([1.5, 0.3, -0.2])
    x0 = np.array([1.0, 2.0, 0.3, 0.2, 0.0, 0.05])

    def f(_t, x):
        de, dn = state_derivative(MODEL, x[:3], x[3:], tau)
        return np.concatenate([de, dn])

    ref = solve_ivp(f, (0, 10), x0, rtol=1e-10, atol=1e-12).y[:, -1]
    eta, nu = x0[:3].copy(), x0[3:].copy()
    for _ in range(200):
        eta, nu = rk4_step(MODEL, eta, nu, tau, 0.05)
    assert np.allclose(eta[:2], ref[:2], atol=1e-4)
    assert wrap_pi(eta[2] - ref[2]) == pytest.approx(0.0, abs=1e-5)
    assert np.allclose(nu, ref[3:], atol=1e-5)


def test_that_the_steady_surge_speed_at_2_newtons_solves_the_damping_cubic():
    u_star = brentq(lambda u: 0.7225 * u + 1.3274 * u * u + 5.8664 * u ** 3 - 2.0, 0.0, 2.0)
    eta, nu = np.zeros(3), np.zeros(3)
    for _ in range(1200):
        eta, nu = rk4_step(MODEL, eta, nu, np.array([2.0, 0, 0]), 0.05)
    assert nu[0] == pytest.approx(u_star, rel=1e-4)
    assert u_star == pytest.approx(0.5787, abs=1e-3)


def test_that_rk4_does_not_mutate_its_inputs():
    eta, nu = np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    e0, n0 = eta.copy(), nu.copy()
    rk4_step(MODEL, eta, nu, np.ones(3), 0.1)
    assert np.array_equal(eta, e0) and np.array_equal(nu, n0)


@pytest.mark.parametrize("a,expected", [(math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
                                        (0.5, 0.5), (-7.0, -7.0 + 2 * math.pi)])
def test_that_wrap_pi_maps_into_the_half_open_interval(a, expected):
    assert wrap_pi(a) == pytest.approx(expected)


def test_that_the_scalar_rk4_matches_the_matrix_form_of_eq_1():
    for _ in range(50):
        eta, nu = rng.uniform(-3, 3, 3), rng.uniform(-0.6, 0.6, 3)
        tau, b, dt = rng.uniform(-2, 2, 3), rng.uniform(-0.5, 0.5, 3), 0.05
        k = [state_derivative(MODEL, eta, nu, tau, b)]
        for a in (0.5, 0.5, 1.0):
            e2, n2 = eta + a * dt * k[-1][0], nu + a * dt * k[-1][1]
            k.append(state_derivative(MODEL, e2, n2, tau, b))
        eta_ref = eta + dt / 6 * (k[0][0] + 2 * k[1][0] + 2 * k[2][0] + k[3][0])
        nu_ref = nu + dt / 6 * (k[0][1] + 2 * k[1][1] + 2 * k[2][1] + k[3][1])
        e1, n1 = rk4_step(MODEL, eta, nu, tau, dt, b)
        assert np.allclose(e1[:2], eta_ref[:2], atol=1e-12) and np.allclose(n1, nu_ref, atol=1e-12)
        assert wrap_pi(e1[2] - eta_ref[2]) == pytest.approx(0.0, abs=1e-12)


def test_that_rk4_many_into_is_rk4_many_to_the_bit_also_in_place():
    """The world steps its vessels in place (rk4_many_into with the outputs its inputs): the same bits as rk4_many's
    fresh arrays and as rk4_step vessel by vessel, over random states, forces and currents."""
    from companion.vessel import VesselModel, load_vessel, rk4_many, rk4_many_into
    rng = np.random.default_rng(77)
    m = VesselModel.from_config(load_vessel("cybership2"))
    for n in (1, 2, 5):
        co, Mi = np.array([m.coeffs] * n), np.array([m.M_inv] * n)
        for _ in range(200):
            eta = np.column_stack([rng.uniform(-50, 50, (n, 2)), rng.uniform(-3.2, 3.2, n)])
            nu = rng.uniform(-0.6, 0.6, (n, 3))
            tau, b = rng.uniform(-2, 2, (n, 3)), rng.uniform(-0.2, 0.2, (n, 3))
            want_eta, want_nu = rk4_many(co, Mi, eta, nu, tau, b, 0.025)
            for i in range(n):
                one_eta, one_nu = rk4_step(m, eta[i], nu[i], tau[i], 0.025, b[i])
                assert one_eta.view(np.int64).tolist() == want_eta[i].view(np.int64).tolist()
                assert one_nu.view(np.int64).tolist() == want_nu[i].view(np.int64).tolist()
            e, v = eta.copy(), nu.copy()
            rk4_many_into(co, Mi, e, v, tau, b, 0.025, e, v)
            assert e.view(np.int64).tolist() == want_eta.view(np.int64).tolist()
            assert v.view(np.int64).tolist() == want_nu.view(np.int64).tolist()
