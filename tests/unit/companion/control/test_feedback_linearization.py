import math

import numpy as np
import pytest

from companion.control.feedback_linearization import (ControlSettings, pd_feedback_linearization, via_point,
                                                      via_point_lead_s)
from companion.vessel import VesselModel, load_vessel, rk4_step

MODEL = VesselModel.from_config(load_vessel("cybership2"))
UNSATURATED = ControlSettings(tau_max=(1e9, 1e9, 1e9))


def test_that_the_closed_loop_follows_eq_5_by_the_critically_damped_solution():
    # e(t) = (e0 + (e0_dot + w e0) t) exp(-w t) for zeta = 1, each NED axis independently
    w = 0.8
    eta_ref = np.array([2.0, -1.0, 0.3])
    eta, nu = np.zeros(3), np.zeros(3)
    e0 = eta - eta_ref
    dt = 0.005
    for k in range(1, 1601):
        tau, _ = pd_feedback_linearization(MODEL, eta, nu, eta_ref, w, UNSATURATED)
        eta, nu = rk4_step(MODEL, eta, nu, tau, dt)
        if k % 400 == 0:
            t = k * dt
            expected = (e0 + w * e0 * t) * math.exp(-w * t)
            err = eta - eta_ref
            assert np.allclose(err, expected, atol=2e-3), (t, err, expected)


def test_that_the_generalized_force_is_saturated_at_tau_max():
    s = ControlSettings()
    tau, raw = pd_feedback_linearization(MODEL, np.zeros(3), np.zeros(3), np.array([50.0, 50.0, 3.0]), 4.0, s)
    assert np.all(np.abs(tau) <= 2.0 + 1e-12) and np.max(np.abs(raw)) > 2.0


def test_that_the_heading_error_is_wrapped_the_short_way():
    # at heading 179 deg a reference of -179 deg is 2 deg to starboard: positive yaw torque
    s = UNSATURATED
    eta = np.array([0.0, 0.0, math.radians(179)])
    tau, _ = pd_feedback_linearization(MODEL, eta, np.zeros(3), np.array([0.0, 0.0, math.radians(-179)]), 1.0, s)
    assert tau[2] > 0
    assert tau[2] == pytest.approx(MODEL.M[2, 2] * math.radians(2), rel=1e-6)


def test_that_the_via_point_lead_makes_the_hull_settle_at_the_chosen_velocity():
    V = np.array([0.3, 0.1])
    w, s = 4.0, ControlSettings()
    eta, nu = np.array([0.0, 0.0, math.atan2(V[1], V[0])]), np.zeros(3)
    for _ in range(1200):
        ref = via_point(eta, V, via_point_lead_s(w, s.zeta), s.heading_hold_radius_m)
        tau, _ = pd_feedback_linearization(MODEL, eta, nu, ref, w, s)
        eta, nu = rk4_step(MODEL, eta, nu, tau, 0.05)
    c, sn = math.cos(eta[2]), math.sin(eta[2])
    vel = np.array([c * nu[0] - sn * nu[1], sn * nu[0] + c * nu[1]])
    assert np.allclose(vel, V, atol=2e-3)


def settle_velocity(V, lead_s, w=4.0, steps=1200):
    """Velocity over ground after 60 s of the via-point loop q_ref = q + lead V (Cybership II, RK4)."""
    s = ControlSettings()
    eta, nu = np.array([0.0, 0.0, math.atan2(V[1], V[0])]), np.zeros(3)
    for _ in range(steps):
        ref = via_point(eta, V, lead_s, s.heading_hold_radius_m)
        tau, _ = pd_feedback_linearization(MODEL, eta, nu, ref, w, s)
        eta, nu = rk4_step(MODEL, eta, nu, tau, 0.05)
    c, sn = math.cos(eta[2]), math.sin(eta[2])
    return np.array([c * nu[0] - sn * nu[1], sn * nu[0] + c * nu[1]])


def test_that_the_paper_lead_of_h_drives_the_hull_at_twice_v():
    # q_ref = q + h V with h = 1 s and omega = 4, simulated: the hull settles at 2 V, not V
    V = np.array([0.12, 0.05])
    np.testing.assert_allclose(settle_velocity(V, 1.0), 2.0 * V, atol=3e-3)
    np.testing.assert_allclose(settle_velocity(V, via_point_lead_s(4.0, 1.0)), V, atol=2e-3)


def test_that_a_near_via_point_holds_the_heading():
    eta = np.array([1.0, 1.0, 0.7])
    ref = via_point(eta, np.array([0.001, -0.001]), 0.5, 0.02)
    assert ref[2] == 0.7
    ref = via_point(eta, np.array([0.0, -0.3]), 0.5, 0.02)
    assert ref[2] == pytest.approx(-math.pi / 2)


def test_that_the_force_is_eq_4_in_matrix_form_with_the_reference_derivatives_and_disturbance():
    # tau = -R' b + C(nu) nu + D(nu) nu + M R' (eta_ref_ddot - K_d e_dot - K_p e - R_dot nu), e_dot = R nu - eta_ref_dot,
    # built from the vessel's own C and D matrices and a 3x3 R(psi): independent of the compiled kernel's flops
    from companion.vessel import coriolis_matrix, damping_matrix
    rng = np.random.default_rng(5)
    h = load_vessel("cybership2").hydrodynamics
    for _ in range(50):
        eta, nu = rng.normal(0, 2, 3), rng.normal(0, 0.3, 3)
        ref, rdot, rddot, b = eta + rng.normal(0, 1, 3), rng.normal(0, 0.2, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 3)
        w, zeta = rng.uniform(0.3, 5.0), rng.uniform(0.5, 1.5)
        s = ControlSettings(zeta=zeta, tau_max=(1e9, 1e9, 1e9))
        c, sn, r = math.cos(eta[2]), math.sin(eta[2]), nu[2]
        R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        R_dot = r * np.array([[-sn, -c, 0.0], [c, -sn, 0.0], [0.0, 0.0, 0.0]])
        e = eta - ref
        e[2] = math.remainder(e[2], 2 * math.pi)
        e_dot = R @ nu - rdot
        expected = (-R.T @ b + coriolis_matrix(h, nu) @ nu + damping_matrix(h, nu) @ nu
                    + MODEL.M @ R.T @ (rddot - 2 * zeta * w * e_dot - w * w * e - R_dot @ nu))
        tau, raw = pd_feedback_linearization(MODEL, eta, nu, ref, w, s, eta_ref_dot=rdot, eta_ref_ddot=rddot, b_ned=b)
        np.testing.assert_allclose(raw, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(tau, raw)
        tau0, _ = pd_feedback_linearization(MODEL, eta, nu, ref, w, s)   # the same without them
        expected0 = (coriolis_matrix(h, nu) @ nu + damping_matrix(h, nu) @ nu
                     + MODEL.M @ R.T @ (-2 * zeta * w * (R @ nu) - w * w * e - R_dot @ nu))
        np.testing.assert_allclose(tau0, expected0, rtol=1e-12, atol=1e-12)


def test_that_an_infinite_heading_is_the_same_error_as_before():
    with pytest.raises(ValueError):
        pd_feedback_linearization(MODEL, np.array([0.0, 0.0, math.inf]), np.zeros(3), np.zeros(3), 1.0, ControlSettings())
