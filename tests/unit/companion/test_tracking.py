"""Traffic tracking: convergence, consistency, gating, expiry, ordering, uncertainty growth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from companion.config import ConfigError, from_mapping
from companion.tracking import Report, Tracker, TrackingSettings, cog_sog_velocity

AIS_POS_SIGMA_M = 2.0
AIS_COG_SIGMA_RAD = math.radians(3.0)
AIS_SOG_SIGMA_MPS = 0.1


def ais_report(ident, t_s, pos, vel, rng, *, with_velocity=True):
    """A noisy AIS-like report of a true state: 2 m position, 3 deg COG, 0.1 m/s SOG."""
    z_pos = pos + rng.normal(0.0, AIS_POS_SIGMA_M, 2)
    if not with_velocity:
        return Report(ident, t_s, z_pos, None, 3.5, 2.0, pos_sigma_m=AIS_POS_SIGMA_M)
    sog = math.hypot(*vel) + rng.normal(0.0, AIS_SOG_SIGMA_MPS)
    cog = math.atan2(vel[1], vel[0]) + rng.normal(0.0, AIS_COG_SIGMA_RAD)
    z_vel, cov = cog_sog_velocity(cog, sog, AIS_COG_SIGMA_RAD, AIS_SOG_SIGMA_MPS)
    return Report(ident, t_s, z_pos, z_vel, 3.5, 2.0, pos_sigma_m=AIS_POS_SIGMA_M, vel_cov_ned_mps2=cov)


TRUTH_STEP_S = 0.01


def sail_white_acceleration(x, dt_s, accel_psd_m2ps3, rng, step_s=TRUTH_STEP_S):
    """The truth [n, e, v_n, v_e] after dt_s of continuous white-acceleration motion, integrated at a fine
    step (velocity a Wiener process of spectral density q per axis, position by the trapezoid rule), not
    with the tracker's own transition or Q."""
    n = max(1, int(round(dt_s / step_s)))
    h = dt_s / n
    dv = rng.normal(0.0, math.sqrt(accel_psd_m2ps3 * h), (n, 2)) if accel_psd_m2ps3 > 0 else np.zeros((n, 2))
    v = x[2:] + np.vstack([np.zeros(2), np.cumsum(dv, axis=0)])          # v at the n + 1 step ends
    pos = x[:2] + h * (0.5 * (v[:-1] + v[1:])).sum(axis=0)
    return np.concatenate([pos, v[-1]])


def test_that_the_truth_integrator_has_the_textbook_moments_of_white_acceleration():
    # Independent check of the helper against the closed form q [[dt^3/3, dt^2/2], [dt^2/2, dt]] per axis.
    rng = np.random.default_rng(7)
    q, dt = 0.05, 4.0
    xs = np.array([sail_white_acceleration(np.array([0.0, 0.0, 1.0, 0.0]), dt, q, rng, step_s=0.05)
                   for _ in range(4000)])
    assert xs[:, 0].mean() == pytest.approx(4.0, abs=0.1)
    cov = np.cov(xs[:, [0, 2]].T)
    assert cov[0, 0] == pytest.approx(q * dt ** 3 / 3, rel=0.1)
    assert cov[0, 1] == pytest.approx(q * dt ** 2 / 2, rel=0.1)
    assert cov[1, 1] == pytest.approx(q * dt, rel=0.1)


def run_ais_track(seed, settings, truth_accel_psd_m2ps3, duration_s=300.0):
    """Truth reported every U(2, 10) s; returns (error of the estimate at the last report, NEES).

    The truth's velocity is a random walk of spectral density truth_accel_psd_m2ps3 (0: a ship
    holding course and speed; the filter's own q: the truth its model assumes)."""
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 3.0 * math.cos(1.0), 3.0 * math.sin(1.0)])
    tracker = Tracker(settings)
    t = 0.0
    while True:
        tracker.update(ais_report("mmsi:1", t, x[:2], x[2:], rng))
        dt = rng.uniform(2.0, 10.0)
        if t + dt > duration_s:
            break
        x = sail_white_acceleration(x, dt, truth_accel_psd_m2ps3, rng)
        t += dt
    t_est, x_est, p_est = tracker.state("mmsi:1")
    assert t_est == t
    err = x - x_est
    return err, float(err @ np.linalg.solve(p_est, err))


SHIP_ACCEL_PSD_M2PS3 = 0.002  # a ship holding course: much stiffer than the agile-USV default


@pytest.fixture(scope="module")
def steady_ais_runs():
    settings = TrackingSettings(accel_psd_m2ps3=SHIP_ACCEL_PSD_M2PS3)
    return [run_ais_track(seed, settings, 0.0) for seed in range(200)]


@pytest.fixture(scope="module")
def model_matched_ais_runs():
    settings = TrackingSettings()
    return [run_ais_track(seed, settings, settings.accel_psd_m2ps3) for seed in range(200, 400)]


def test_that_ais_like_reports_converge_to_about_half_the_single_report_error(steady_ais_runs):
    rng = np.random.default_rng(99)
    raw = [ais_report("x", 0.0, np.zeros(2), np.array([3.0 * math.cos(1.0), 3.0 * math.sin(1.0)]), rng)
           for _ in range(4000)]
    raw_vel_p95 = np.percentile([math.hypot(*(r.vel_ned_mps - [3.0 * math.cos(1.0), 3.0 * math.sin(1.0)])) for r in raw], 95)
    raw_pos_p95 = np.percentile([math.hypot(*r.pos_ned_m) for r in raw], 95)
    vel_p95 = np.percentile([math.hypot(*err[2:]) for err, _ in steady_ais_runs], 95)
    pos_p95 = np.percentile([math.hypot(*err[:2]) for err, _ in steady_ais_runs], 95)
    # measured: velocity 0.17 m/s vs 0.31 raw, position 2.5 m vs 4.9 raw (200 seeds, 5 min each)
    assert vel_p95 < 0.65 * raw_vel_p95
    assert vel_p95 < 0.2
    assert pos_p95 < 0.6 * raw_pos_p95


def test_that_the_filter_is_consistent_by_the_nees_test(model_matched_ais_runs):
    nees = np.array([n for _, n in model_matched_ais_runs])
    n_runs = len(nees)
    lo, hi = chi2.ppf([0.005, 0.995], df=4 * n_runs) / n_runs
    assert lo < nees.mean() < hi


def test_that_cog_sog_velocity_covariance_matches_a_monte_carlo_estimate():
    rng = np.random.default_rng(1)
    cog, sog, s_cog, s_sog = 0.7, 4.0, math.radians(3.0), 0.1
    samples = [(sog + rng.normal(0, s_sog)) * np.array([math.cos(c), math.sin(c)])
               for c in cog + rng.normal(0, s_cog, 20000)]
    vel, cov = cog_sog_velocity(cog, sog, s_cog, s_sog)
    np.testing.assert_allclose(vel, np.mean(samples, axis=0), atol=0.01)  # first order: E[cos] bias 0.1 %
    np.testing.assert_allclose(cov, np.cov(np.array(samples).T), rtol=0.05, atol=1e-4)


def steady_track(settings, n=10, dt=5.0):
    """A contact at 2 m/s north, reported exactly every dt s from t = 0."""
    tracker = Tracker(settings)
    for i in range(n):
        t = i * dt
        tracker.update(Report("sysid:2", t, np.array([2.0 * t, 0.0]), np.array([2.0, 0.0]), 3.5, 2.0, 1.0, 0.1))
    return tracker, (n - 1) * dt


def test_that_a_contact_silent_past_the_expiry_leaves_and_is_counted():
    settings = TrackingSettings(expiry_s=30.0)
    tracker, t_last = steady_track(settings)
    assert tracker.expire(t_last + 29.0) == []
    assert tracker.expire(t_last + 31.0) == ["sysid:2"]
    assert tracker.obstacles_at(t_last + 31.0) == []
    assert tracker.counters.expired == 1


def test_that_a_wild_jump_is_gated_and_leaves_the_track_unchanged():
    tracker, t_last = steady_track(TrackingSettings())
    before = tracker.state("sysid:2")
    jump = Report("sysid:2", t_last + 5.0, np.array([2.0 * (t_last + 5.0), 150.0]), None, 3.5, 2.0, 1.0)
    assert tracker.update(jump) is False
    after = tracker.state("sysid:2")
    assert before[0] == after[0]
    np.testing.assert_array_equal(before[1], after[1])
    assert tracker.counters.gated == 1


def test_that_consistent_gated_reports_restart_the_track_and_inconsistent_ones_do_not():
    settings = TrackingSettings(reinit_after=3)
    tracker, t_last = steady_track(settings)
    rng = np.random.default_rng(0)
    for i in range(6):  # wild reports scattered around: each is gated, none agrees with the last
        t = t_last + 5.0 * (i + 1)
        far = np.array([2.0 * t, 0.0]) + rng.choice([-1, 1], 2) * rng.uniform(200.0, 400.0, 2)
        assert tracker.update(Report("sysid:2", t, far, None, 3.5, 2.0, 1.0)) is False
    assert tracker.counters.reinitialised == 0
    t0 = t_last + 40.0
    accepted = [tracker.update(Report("sysid:2", t0 + 5.0 * i, np.array([500.0, 20.0 + 1.0 * 5.0 * i]),
                                      np.array([0.0, 1.0]), 3.5, 2.0, 1.0, 0.1)) for i in range(3)]
    assert accepted == [False, False, True]
    assert tracker.counters.reinitialised == 1
    _, x, _ = tracker.state("sysid:2")
    np.testing.assert_allclose(x, [500.0, 30.0, 0.0, 1.0], atol=1.0)


def test_that_out_of_order_reports_are_replayed_to_the_same_state_as_sorted_ones():
    rng = np.random.default_rng(3)
    truth_t = np.cumsum(rng.uniform(1.0, 3.0, 30))
    reports = [ais_report("mmsi:9", t, np.array([1.5 * t, -0.5 * t]), np.array([1.5, -0.5]), rng) for t in truth_t]
    shuffled = list(reports)
    for i in range(1, len(shuffled) - 1, 3):  # swap neighbours: each late report is 1-3 s late
        shuffled[i], shuffled[i + 1] = shuffled[i + 1], shuffled[i]
    in_order, late = Tracker(TrackingSettings()), Tracker(TrackingSettings())
    for r in reports:
        in_order.update(r)
    for r in shuffled:
        assert late.update(r)
    assert late.counters.out_of_order == 10
    t_a, x_a, p_a = in_order.state("mmsi:9")
    t_b, x_b, p_b = late.state("mmsi:9")
    assert t_a == t_b
    np.testing.assert_allclose(x_b, x_a, atol=1e-9)
    np.testing.assert_allclose(p_b, p_a, atol=1e-9)


def test_that_a_report_older_than_the_kept_history_is_dropped_as_too_old():
    tracker, t_last = steady_track(TrackingSettings(history_length=4), n=10)
    before = tracker.state("sysid:2")
    assert tracker.update(Report("sysid:2", 1.0, np.array([2.0, 0.0]), None, 3.5, 2.0, 1.0)) is False
    assert tracker.counters.too_old == 1
    np.testing.assert_array_equal(tracker.state("sysid:2")[1], before[1])


def test_that_a_duplicate_report_is_rejected_and_changes_nothing():
    tracker, t_last = steady_track(TrackingSettings())
    before = tracker.state("sysid:2")
    dup = Report("sysid:2", t_last, np.array([2.0 * t_last + 0.5, 0.0]), np.array([2.0, 0.0]), 3.5, 2.0, 1.0, 0.1)
    assert tracker.update(dup) is False
    old = Report("sysid:2", t_last - 10.0, np.array([2.0 * (t_last - 10.0), 0.0]), None, 3.5, 2.0, 1.0)
    assert tracker.update(old) is False  # a re-send of a report already applied, also a duplicate
    assert tracker.counters.duplicates == 2
    np.testing.assert_array_equal(tracker.state("sysid:2")[2], before[2])


def test_that_uncertainty_and_disc_grow_between_reports_as_the_hand_formula_says():
    settings = TrackingSettings(accel_psd_m2ps3=0.05, disc_sigma_factor=2.0)
    tracker = Tracker(settings)
    tracker.update(Report("sysid:3", 10.0, np.array([0.0, 0.0]), np.array([1.0, 0.0]), 3.5, 2.0, 2.0, 0.5))
    sigmas = []
    for dt in (0.0, 2.0, 5.0, 10.0, 20.0):
        (ob,) = tracker.obstacles_at(10.0 + dt)
        # per axis: sigma_p^2 + dt^2 sigma_v^2 + q dt^3 / 3 (P starts diagonal, axes identical)
        expected = math.sqrt(2.0**2 + dt**2 * 0.5**2 + 0.05 * dt**3 / 3.0)
        assert ob.pos_sigma_m == pytest.approx(expected, rel=1e-9)
        assert ob.disc_radius_m == pytest.approx(3.5 + 2.0 * expected, rel=1e-9)
        np.testing.assert_allclose(ob.pos_ned_m, [dt, 0.0])
        sigmas.append(ob.pos_sigma_m)
    assert np.all(np.diff(sigmas) > 0)
    assert tracker.state("sysid:3")[0] == 10.0  # prediction does not move the filter


def test_that_the_disc_growth_is_the_time_derivative_of_the_disc():
    settings = TrackingSettings(accel_psd_m2ps3=0.05, disc_sigma_factor=2.0)
    tracker = Tracker(settings)
    tracker.update(Report("sysid:3", 10.0, np.array([0.0, 0.0]), np.array([1.0, 0.0]), 3.5, 2.0, 2.0, 0.5))
    for dt in (0.0, 2.0, 5.0, 10.0):
        (ob,) = tracker.obstacles_at(10.0 + dt)
        # sigma^2 = 4 + 0.25 dt^2 + 0.05 dt^3 / 3: 2 sigma sigma' = 0.5 dt + 0.05 dt^2; disc' = 2 sigma'
        sigma = math.sqrt(4.0 + 0.25 * dt**2 + 0.05 * dt**3 / 3.0)
        assert ob.disc_growth_mps == pytest.approx(2.0 * (0.5 * dt + 0.05 * dt**2) / (2.0 * sigma), rel=1e-9, abs=1e-12)
    # a correlated covariance (COG/SOG velocity noise, a second report): against a central difference of the disc
    cov = np.array([[0.04, 0.03], [0.03, 0.09]])
    tracker.update(Report("sysid:3", 14.0, np.array([4.3, 0.4]), np.array([1.0, 0.2]), 3.5, 2.0, 1.5,
                          vel_cov_ned_mps2=cov))
    for t in (14.0, 16.5, 25.0):
        (ob,) = tracker.obstacles_at(t)
        (lo,), (hi,) = tracker.obstacles_at(t - 1e-4), tracker.obstacles_at(t + 1e-4)
        assert ob.disc_growth_mps > 0.0
        assert ob.disc_growth_mps == pytest.approx((hi.disc_radius_m - lo.disc_radius_m) / 2e-4, rel=1e-5)


def test_that_tracking_settings_load_from_a_table_and_reject_out_of_range_values():
    s = from_mapping(TrackingSettings, {"expiry_s": 60.0, "reinit_after": 4}, source="companion.toml", prefix="tracking")
    assert (s.expiry_s, s.reinit_after) == (60.0, 4)
    with pytest.raises(ConfigError, match="tracking.gate_probability"):
        from_mapping(TrackingSettings, {"gate_probability": 1.5}, source="companion.toml", prefix="tracking")


def test_that_the_closed_form_position_prediction_matches_the_full_kalman_predict():
    from companion.tracking import predict_state, predicted_position
    rng = np.random.default_rng(5)
    for _ in range(200):
        L = rng.normal(size=(4, 4))
        p = L @ L.T + 0.1 * np.eye(4)
        x = rng.normal(size=4)
        dt = float(rng.uniform(-2.0, 12.0))
        xf, pf = predict_state(x, p, dt, 0.02)
        pos, vel, sigma = predicted_position(x, p, dt, 0.02)
        assert np.allclose(pos, xf[:2]) and np.allclose(vel, xf[2:])
        assert sigma == pytest.approx(math.sqrt(np.linalg.eigvalsh(pf[:2, :2])[-1]), rel=1e-9)


def test_that_all_tracks_predicted_at_once_match_the_full_kalman_predict_of_each():
    from companion.tracking import predict_state
    settings = TrackingSettings(accel_psd_m2ps3=0.03, disc_sigma_factor=2.0)
    tracker = Tracker(settings)
    rng = np.random.default_rng(11)
    for i in range(12):                      # tracks of different ages with correlated covariances
        pos, vel = rng.uniform(-80, 80, 2), rng.uniform(-2, 2, 2)
        for t in (0.0, 3.0 + i, 7.0 + 2 * i):
            tracker.update(ais_report(f"mmsi:{i}", t, pos + t * vel, vel, rng))
    obs = tracker.obstacles_at(40.0)
    assert [o.ident for o in obs] == sorted(tracker.idents)
    for ob in obs:
        t0, x, p = tracker.state(ob.ident)
        xf, pf = predict_state(x, p, 40.0 - t0, 0.03)
        sigma = math.sqrt(np.linalg.eigvalsh(pf[:2, :2])[-1])
        np.testing.assert_allclose(ob.pos_ned_m, xf[:2], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ob.vel_ned_mps, xf[2:], rtol=1e-12, atol=1e-12)
        assert ob.pos_sigma_m == pytest.approx(sigma, rel=1e-9)
        assert ob.disc_radius_m == pytest.approx(3.5 + 2.0 * sigma, rel=1e-9)


# -- one track per contact from two sources (direct NMEA and AIS_VESSEL) ------------------------------
def test_that_the_preferred_source_owns_a_contact_while_it_reports_it_and_others_are_counted_duplicates():
    from companion.tracking import SourcePreference
    pref = SourcePreference("nmea", hold_s=30.0)
    assert pref.accept("mmsi:1", "mavlink", 0.0)            # not heard directly yet: tracked from AIS_VESSEL
    assert pref.accept("mmsi:1", "nmea", 1.0)
    assert not pref.accept("mmsi:1", "mavlink", 2.0)        # the same ship relayed by the autopilot
    assert not pref.accept("mmsi:1", "mavlink", 31.0)
    assert pref.accept("mmsi:2", "mavlink", 2.0)            # another ship the direct feed does not hear
    assert pref.accept("mmsi:1", "mavlink", 31.5)           # direct silent for more than hold_s: back to AIS_VESSEL
    assert pref.duplicates == {"mavlink": 2}


def test_that_both_sources_feed_one_track_per_mmsi():
    from companion.tracking import SourcePreference
    tracker, pref = Tracker(TrackingSettings()), SourcePreference("nmea", hold_s=30.0)
    for k in range(10):
        t = 2.0 * k
        pos = np.array([0.0, 1.0 * t])
        for source, dt in (("nmea", 0.0), ("mavlink", 0.4)):   # the relay hears the same report later
            if pref.accept("mmsi:7", source, t + dt):
                tracker.update(Report("mmsi:7", t + dt, pos, np.array([0.0, 1.0]), 5.0, 3.0))
    assert tracker.idents == ["mmsi:7"]
    assert tracker.counters.accepted == 10 and pref.duplicates == {"mavlink": 10}


def test_that_a_kept_contact_outlives_expiry_until_the_hold_limit():
    tracker = Tracker(TrackingSettings(expiry_s=30.0, lost_hold_max_s=120.0))
    for ident in ("mmsi:1", "mmsi:2"):
        tracker.update(Report(ident, 0.0, np.zeros(2), np.zeros(2), 5.0, 3.0))
    assert tracker.expire(31.0, keep={"mmsi:1"}) == ["mmsi:2"]     # silent 31 s: only the kept one stays
    assert tracker.expire(120.0, keep={"mmsi:1"}) == []
    assert tracker.expire(120.5, keep={"mmsi:1"}) == ["mmsi:1"]    # held at most lost_hold_max_s
    assert tracker.counters.expired == 2


# -- the bounded table (issue 13: a flood of MMSIs) ---------------------------------------------
def test_that_threat_keys_give_the_hand_computed_time_to_disc_contact():
    from companion.tracking import threat_keys
    pos = np.array([[100.0, 0.0], [5.0, 0.0], [-100.0, 0.0], [100.0, 20.0], [100.0, 6.0], [5000.0, 0.0]])
    vel = np.array([[-5.0, 0.0], [1.0, 0.0], [-5.0, 0.0], [-5.0, 0.0], [-5.0, 0.0], [-5.0, 0.0]])
    reach = np.full(6, 10.0)
    t, sep = threat_keys(pos, vel, reach, horizon_s=600.0)
    # head-on: (100 - 10) / 5; overlapping now: 0; opening: never; passes 20 m abeam of a 10 m reach: never;
    # passes 6 m abeam: (100 - 5 t)^2 + 36 = 100 -> t = 92 / 5; 4990 m / 5 m/s = 998 s > horizon: never
    assert t.tolist() == pytest.approx([18.0, 0.0, math.inf, math.inf, 18.4, math.inf])
    assert sep.tolist() == pytest.approx([90.0, -5.0, 90.0, math.hypot(100, 20) - 10, math.hypot(100, 6) - 10, 4990.0])


def report_at(ident, t_s, pos, vel=(0.0, 0.0), disc=5.0):
    return Report(ident, t_s, np.array(pos, float), np.array(vel, float), disc, 2.0)


def test_that_a_full_table_drops_the_least_threatening_contact_for_a_more_threatening_one():
    tracker = Tracker(TrackingSettings(max_tracks=3))
    tracker.set_own(np.zeros(2), np.array([2.0, 0.0]), 5.0)     # own ship heading north at 2 m/s
    tracker.update(report_at("mmsi:1", 0.0, (0.0, 300.0)))        # abeam, 300 m: never meets, nearest
    tracker.update(report_at("mmsi:2", 0.0, (0.0, -800.0)))       # abeam, 800 m: never meets
    tracker.update(report_at("mmsi:3", 0.0, (0.0, 2000.0)))       # abeam, 2 km: never meets, the least threat
    assert tracker.update(report_at("mmsi:4", 1.0, (400.0, 0.0), (-3.0, 0.0)))   # head-on: meets in 78 s
    assert tracker.idents == ["mmsi:1", "mmsi:2", "mmsi:4"]
    assert not tracker.update(report_at("mmsi:5", 1.0, (0.0, 5000.0)))          # further than all: dropped
    assert tracker.idents == ["mmsi:1", "mmsi:2", "mmsi:4"]
    c = tracker.counters
    assert (c.accepted, c.evicted, c.capped) == (4, 1, 1)
    # a known contact's reports are never capped, and a second report of a dropped one is ranked again
    assert tracker.update(report_at("mmsi:2", 2.0, (0.0, -800.0)))
    assert tracker.update(report_at("mmsi:5", 3.0, (10.0, 1.0)))                 # now overlapping us
    assert "mmsi:5" in tracker.idents and "mmsi:2" not in tracker.idents


def test_that_ten_thousand_mmsis_keep_the_table_at_its_cap_with_the_threats_in_it():
    settings = TrackingSettings(max_tracks=32)
    tracker = Tracker(settings)
    tracker.set_own(np.zeros(2), np.array([2.0, 0.0]), 5.0)
    threats = {"mmsi:1": ((60.0, 0.0), (-2.0, 0.0)), "mmsi:2": ((0.0, 8.0), (0.0, 0.0))}
    rng = np.random.default_rng(3)
    t = 0.0
    for k in range(10_000):
        t += 0.01
        if k % 1000 == 0:                                        # the real threats keep reporting
            for ident, (pos, vel) in threats.items():
                p = np.array(pos) + np.array(vel) * t
                tracker.update(report_at(ident, t, p, vel))
        ang = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(500.0, 5000.0)
        tracker.update(report_at(f"mmsi:{100_000 + k}", t, (r * math.cos(ang), r * math.sin(ang)),
                                 rng.normal(0.0, 3.0, 2)))
        assert len(tracker) <= settings.max_tracks
    assert set(threats) <= set(tracker.idents)
    assert len(tracker.obstacles_at(t)) == settings.max_tracks
    c = tracker.counters
    # every new ident was either refused or admitted, and each admission past the cap evicted one
    assert c.capped + c.evicted + settings.max_tracks == 10_000 + len(threats)


def test_that_clearing_the_tracks_keeps_the_counters():
    tracker, t_last = steady_track(TrackingSettings())
    accepted = tracker.counters.accepted
    tracker.clear()
    assert len(tracker) == 0
    assert tracker.counters.accepted == accepted and tracker.counters.cleared == 1


def test_that_the_source_preference_forgets_contacts_past_its_hold_under_a_flood():
    from companion.tracking import SourcePreference
    pref = SourcePreference("nmea", hold_s=30.0)
    for k in range(20_000):
        pref.accept(f"mmsi:{k}", "nmea", k * 0.1)                # 10 new ships a second
        assert len(pref._last_preferred_s) <= 2048
    assert not pref.accept("mmsi:19999", "mavlink", 2000.0)      # the recent one is still held


# -- plausibility -------------------------------------------------------------------------------
def _at(ident, t_s, pos, sigma=1.0, antenna=None):
    return Report(ident, t_s, np.array(pos, float), None, 3.5, 2.0, sigma,
                  antenna_ned_m=None if antenna is None else np.array(antenna, float))


def test_that_a_report_inside_our_hull_is_refused_and_counted_whatever_its_ident():
    tracker = Tracker(TrackingSettings())
    tracker.set_own(np.zeros(2), np.array([1.0, 0.0]), 3.5, hull_radius_m=1.0, t_s=10.0)
    # at t = 10.5 we are at (0.5, 0): 0.3 m from there is inside our 1 m hull, 1.2 m is outside
    assert tracker.update(_at("mmsi:1", 10.5, [0.8, 0.0])) is False
    assert tracker.update(_at("sysid:2", 10.5, [0.5, -0.9])) is False
    assert tracker.update(_at("mmsi:3", 10.5, [1.7, 0.0])) is True
    # a hull centre 50 m off, derived from an AIS antenna that sits on us: refused too
    assert tracker.update(_at("mmsi:4", 10.5, [50.0, 0.0], antenna=[0.5, 0.2])) is False
    # a report 2 s from our known position is not judged (our track over 2 s is not known well enough)
    assert tracker.update(_at("mmsi:5", 12.0, [0.0, 0.0])) is True
    assert tracker.counters.implausible_inside_hull == 3
    assert tracker.idents == ["mmsi:3", "mmsi:5"]


def test_that_without_our_hull_radius_nothing_is_refused_as_inside_it():
    tracker = Tracker(TrackingSettings())
    tracker.set_own(np.zeros(2), np.zeros(2), 3.5)           # the table cap's call: no hull, no time
    assert tracker.update(_at("mmsi:1", 0.0, [0.0, 0.0])) is True
    assert tracker.counters.implausible_inside_hull == 0


def test_that_a_teleport_faster_than_any_vessel_is_refused_and_never_restarts_the_track():
    settings = TrackingSettings(max_jump_speed_mps=60.0, reinit_after=3)
    tracker, t_last = steady_track(settings)                  # at (90, 0) at t = 45, pos sigma 1 m
    before = tracker.state("sysid:2")
    # 1 s later: 60 m/s * 1 s + 3 * (1 + 1) m = 66 m reach; 70 m away is a teleport, three times over
    for _ in range(3):
        assert tracker.update(_at("sysid:2", t_last + 1.0, [2.0 * t_last + 70.0, 0.0])) is False
    assert tracker.counters.implausible_jump == 3
    assert tracker.counters.duplicates == 0 and tracker.counters.reinitialised == 0
    np.testing.assert_array_equal(tracker.state("sysid:2")[1], before[1])
    # 60 m away can be a vessel (an unlikely one: the innovation gate refuses it instead)
    assert tracker.update(_at("sysid:2", t_last + 1.0, [2.0 * t_last + 60.0, 0.0])) is False
    assert tracker.counters.gated == 1 and tracker.counters.implausible_jump == 3


def test_that_the_filter_arithmetic_is_filterpys_predict_update_and_q_to_the_bit():
    """predict_state / kalman_update / process_noise are filterpy's functions without their argument handling:
    the same numbers, bit for bit, on random states, covariances, steps (either sign) and measurements of both sizes."""
    from filterpy.common import Q_continuous_white_noise
    from filterpy.kalman import predict, update

    from companion.tracking import kalman_update, predict_state, process_noise, transition
    rng = np.random.default_rng(8)
    for _ in range(300):
        L = rng.normal(size=(4, 4))
        p = L @ L.T + 0.1 * np.eye(4)
        x = rng.normal(size=4) * rng.choice([0.0, 1.0, 1e3], 4) if _ else np.full(4, -0.0)   # the sign of zero too
        dt, q = float(rng.uniform(-3.0, 12.0)), float(rng.uniform(1e-4, 1.0))
        q_ref = Q_continuous_white_noise(dim=2, dt=abs(dt), spectral_density=q, block_size=2, order_by_dim=False)
        assert process_noise(dt, q).tobytes() == q_ref.tobytes()
        xp_ref, pp_ref = predict(x, p, F=transition(dt), Q=q_ref)
        xp, pp = predict_state(x, p, dt, q)
        assert xp.tobytes() == xp_ref.tobytes() and pp.tobytes() == pp_ref.tobytes()
        m = int(rng.choice([2, 4]))
        h = np.eye(m, 4)
        lr = rng.normal(size=(m, m))
        r = lr @ lr.T + 0.5 * np.eye(m)
        z = rng.normal(size=m) * 10.0
        xu_ref, pu_ref = update(xp, pp, z, r, h)
        xu, pu = kalman_update(xp, pp, z, r, h)
        assert xu.tobytes() == xu_ref.tobytes() and pu.tobytes() == pu_ref.tobytes()


def _numpy_predicted_discs(x, p, dt, qn):
    """obstacles_at's column formula before its kernel (session 12's code): the bit-for-bit reference."""
    pos = x[:, :2] + dt[:, None] * x[:, 2:]
    a = p[:, 0] + dt * (p[:, 2] + p[:, 8]) + dt * dt * p[:, 10] + qn
    d = p[:, 5] + dt * (p[:, 7] + p[:, 13]) + dt * dt * p[:, 15] + qn
    b = p[:, 1] + dt * (p[:, 3] + p[:, 9]) + dt * dt * p[:, 11]
    return pos, np.sqrt(np.maximum(0.5 * (a + d) + np.sqrt(0.25 * (a - d) ** 2 + b * b), 0.0)), a, d, b


def _numpy_disc_growth(p, dt, sigma, a, d, b, accel_psd_m2ps3, k):
    """obstacles_at's disc growth before it joined the kernel (session 14's numpy columns): the bit-for-bit reference."""
    root = np.sqrt(0.25 * (a - d) ** 2 + b * b)
    qd = accel_psd_m2ps3 * dt * np.abs(dt)
    da = p[:, 2] + p[:, 8] + 2.0 * dt * p[:, 10] + qd
    dd = p[:, 7] + p[:, 13] + 2.0 * dt * p[:, 15] + qd
    db = p[:, 3] + p[:, 9] + 2.0 * dt * p[:, 11]
    tied = root < 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        dlam = 0.5 * (da + dd) + np.where(tied, np.sqrt(0.25 * (da - dd) ** 2 + db * db),
                                          (0.25 * (a - d) * (da - dd) + b * db) / np.where(tied, 1.0, root))
        ok = sigma > 1e-12
        return np.where(ok, np.maximum(k * dlam / (2.0 * np.where(ok, sigma, 1.0)), 0.0), 0.0)


def _assert_kernel_is_the_columns(x, p, dt, qn, q=0.005, k=2.0):
    from companion.tracking import _predicted_discs
    out = _predicted_discs(x, p, dt, qn, q, k)
    pos, sigma, a, d, b = _numpy_predicted_discs(x, p, dt, qn)
    assert out[:, :2].tobytes() == pos.tobytes()
    assert out[:, 2].tobytes() == sigma.tobytes()
    assert out[:, 3:6].tobytes() == np.stack([a, d, b], axis=1).tobytes()
    assert out[:, 6].tobytes() == _numpy_disc_growth(p, dt, sigma, a, d, b, q, k).tobytes()
    return out


def test_that_the_compiled_track_prediction_and_disc_growth_are_the_numpy_column_formulas_to_the_bit():
    rng = np.random.default_rng(14)
    for n in (1, 2, 3, 7, 20, 200):
        for scale in (1e-3, 1.0, 1e3):
            x = rng.normal(size=(n, 4)) * scale
            a = rng.normal(size=(n, 4, 4)) * scale
            p = (a @ a.transpose(0, 2, 1)).reshape(n, 16) + rng.normal(size=(n, 16)) * 1e-3 * scale  # not symmetric
            p[rng.random((n, 16)) < 0.1] = -0.0        # signed zeros in the sums
            dt = rng.normal(size=n) * 20.0
            dt[: n // 3] = 0.0
            dt[n // 3: n // 2] = -dt[n // 3: n // 2] ** 2 * 1e-3   # negative (extrapolated back) as well
            qn = 0.005 * np.abs(dt) ** 3 / 3.0
            _assert_kernel_is_the_columns(x, p, dt, qn, 0.005, 2.0)
            _assert_kernel_is_the_columns(x, p, dt, qn, 0.0, 1.5)
    # a covariance whose largest eigenvalue rounds below zero, a zero, a NaN; a circular one (root 0: the tied
    # branch), one shrinking (growth clipped to 0, and -0.0 to +0.0), an infinite one: np.maximum's and np.where's answers
    x, dt = np.zeros((7, 4)), np.array([0.0, 0.0, 0.0, 1.0, 2.0, -0.0, 3.0])
    p = np.zeros((7, 16))
    p[0, [0, 5]] = -1e-300
    p[2, 0] = np.nan
    p[3, [0, 5, 10, 15]] = 4.0
    p[4, [0, 5]], p[4, [2, 8, 7, 13]] = 9.0, -5.0
    p[5, [0, 5]], p[5, [2, 8, 7, 13, 3, 9]], p[5, [10, 15, 11]] = (1.0, 4.0), -0.0, 1.0   # growth -0.0 before the clip
    p[6, 0] = np.inf
    out = _assert_kernel_is_the_columns(x, p, dt, np.zeros(7), 0.0, 2.0)
    assert math.isnan(out[2, 2]) and out[0, 2] == 0.0 and out[3, 6] > 0.0
    assert out[4, 6] == 0.0 and not np.signbit(out[5, 6])


def test_that_the_gate_and_update_is_predict_then_kalman_update_to_the_bit_with_the_gate_on_its_own_products():
    """_gate_and_update computes the innovation and its covariance once, with np.dot, for the gate and the
    update: the same (x, P) as predict_state + kalman_update, and the same gate decision as with @, on
    reports of both sizes (zeros of either sign included)."""
    from companion.tracking import gate_threshold, kalman_update, predict_state
    rng = np.random.default_rng(5)
    settings = TrackingSettings()
    tracker = Tracker(settings)
    gated = 0
    for i in range(400):
        x = rng.normal(size=4) * 10.0
        x[rng.random(4) < 0.2] = -0.0
        a = rng.normal(size=(4, 4))
        p = a @ a.T + 0.1 * np.eye(4)
        dt = float(rng.uniform(-2.0, 5.0))
        vel = None if i % 3 == 0 else x[2:] + rng.normal(size=2) * (3.0 if i % 7 == 0 else 0.3)
        rep = Report("mmsi:1", 10.0 + dt, x[:2] + rng.normal(size=2) * (30.0 if i % 5 == 0 else 2.0), vel, 3.5, 2.0,
                     pos_sigma_m=float(rng.uniform(0.5, 5.0)))
        got = tracker._gate_and_update(10.0, x, p, rep)
        xp, pp = predict_state(x, p, rep.t_s - 10.0, settings.accel_psd_m2ps3)
        z, h, cov = tracker._measurement(rep)
        y = z - h @ xp
        d2 = float(y @ np.linalg.solve(h @ pp @ h.T + cov, y))
        if d2 > gate_threshold(settings.gate_probability, len(z)):
            assert got is None
            gated += 1
            continue
        want = kalman_update(xp, pp, z, cov, h)
        assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes()
    assert 20 < gated < 300


def _numpy_gate_and_update(tracker, x, p, dt, z, h, cov, gate):
    """Tracker._gate_and_update by numpy's functions (predict_state, the gate on kalman_update's own innovation and
    its covariance, _gain_update): the tracker's numpy path before its one compiled path, the reference."""
    from companion.tracking import _gain_update, gate_threshold, predict_state
    x, p = predict_state(x, p, dt, tracker.settings.accel_psd_m2ps3)
    y = z - np.dot(h, x)
    s_mat = np.dot(np.dot(h, p), h.T) + cov
    if gate and float(y @ np.linalg.solve(s_mat, y)) > gate_threshold(tracker.settings.gate_probability, len(z)):
        return None
    return _gain_update(x, p, y, s_mat, cov, h)


def _blas_builds_agree() -> bool:
    """numba's np.dot (scipy's OpenBLAS) and numpy's own on a few products: the same bits here (session 14 measured 0
    differences in 20 000 cases of each product); a machine whose builds round otherwise skips the bit comparison."""
    import numba

    @numba.njit
    def dot(a, b):
        return np.dot(a, b)

    rng = np.random.default_rng(3)
    for _ in range(50):
        a, b, v = rng.normal(size=(4, 4)), rng.normal(size=(4, 4)), rng.normal(size=4)
        if dot(a, b).tobytes() != np.dot(a, b).tobytes() or dot(a, v).tobytes() != np.dot(a, v).tobytes():
            return False
    return True


def test_that_the_compiled_gate_and_update_gives_numpys_bits_and_refuses_what_is_not_finite():
    """Tracker._gate_and_update runs _gate_update (numba's np.dot and np.linalg.solve: the same BLAS and LAPACK
    calls as numpy's); against numpy's functions on 3000 reports: COG/SOG covariances (a stopped vessel's rank-one
    one too), signed zeros, zero covariance entries, dt = 0 and < 0, the gate on and off, to the bit (where this
    machine's two BLAS builds agree; else to 1e-9 relative); an infinite covariance or a NaN state raises
    _NotFinite, exactly on those 13 cases."""
    from companion.tracking import _NotFinite
    bits = _blas_builds_agree()
    rng = np.random.default_rng(14)
    tracker = Tracker(TrackingSettings())
    updated = gated = refused = 0
    non_finite = set()
    for i in range(3000):
        x = rng.normal(0.0, [50.0, 50.0, 1.0, 1.0]) * (i % 5 != 0)
        if i % 7 == 0:
            x[rng.random(4) < 0.5] = -0.0
        a = rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-2.0, 1.0)
        p = a @ a.T + 1e-3 * np.eye(4)
        if i % 3 == 0:
            p[0, 1] = p[1, 0] = p[0, 3] = p[3, 0] = 0.0
        if i % 499 == 0:
            p[2, 2] = math.inf
            non_finite.add(i)
        if i % 491 == 0:
            x[1] = math.nan
            non_finite.add(i)
        dt = float(rng.choice([0.0, 0.1, 2.0, -1.5, 10.0])) * float(rng.uniform(0.5, 1.5))
        vel = None if i % 4 == 0 else cog_sog_velocity(rng.uniform(-3.0, 3.0), abs(rng.normal()) * (i % 6 != 1),
                                                        0.05, 0.1)
        rep = Report("mmsi:1", 10.0 + dt, x[:2] + dt * x[2:] + rng.normal(0.0, 3.0, 2) * (i % 9 != 2),
                     None if vel is None else vel[0], 5.0, 2.0, pos_sigma_m=float(rng.uniform(0.5, 5.0)),
                     vel_cov_ned_mps2=None if vel is None else vel[1])
        gate = i % 11 != 0
        if i in non_finite:
            with pytest.raises(_NotFinite):
                tracker._gate_and_update(10.0, x, p, rep, gate=gate)
            refused += 1
            continue
        z, h, cov = tracker._measurement(rep)
        want = _numpy_gate_and_update(tracker, x, p, rep.t_s - 10.0, z, h, cov, gate)
        got = tracker._gate_and_update(10.0, x, p, rep, gate=gate)
        if want is None:
            assert got is None
            gated += 1
            continue
        if bits:
            assert got[0].tobytes() == want[0].tobytes() and got[1].tobytes() == want[1].tobytes(), i
        else:
            np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(got[1], want[1], rtol=1e-9, atol=1e-9)
        updated += 1
    assert updated > 1500 and gated > 300 and refused == len(non_finite) == 13


def test_that_a_report_whose_kalman_update_is_not_finite_is_refused_and_the_track_kept():
    """A NaN position (no decoder lets one through; a direct caller could), an infinite covariance in the track and a
    NaN report slotted in out of order: each refused and counted not_finite, the track's state as it was."""
    tracker = Tracker(TrackingSettings())
    for k in range(3):
        assert tracker.update(Report("a", 2.0 * k, np.array([10.0 + 0.6 * k, 0.0]), np.array([0.3, 0.0]), 5.0, 2.0))
    before = tracker.state("a")
    assert not tracker.update(Report("a", 6.0, np.array([math.nan, 0.0]), np.array([0.3, 0.0]), 5.0, 2.0))
    assert not tracker.update(Report("a", 3.0, np.array([11.0, math.nan]), None, 5.0, 2.0))   # out of order
    after = tracker.state("a")
    assert after[0] == before[0] and after[1].tobytes() == before[1].tobytes() and after[2].tobytes() == before[2].tobytes()
    assert tracker.counters.not_finite == 2 and tracker.counters.accepted == 3
    from companion.tracking import _NotFinite
    with pytest.raises(_NotFinite):    # ungated (a replay's): numba's solve sees no NaN, the answer has them
        tracker._gate_and_update(before[0], before[1], before[2],
                                 Report("a", 6.0, np.array([math.nan, 0.0]), None, 5.0, 2.0), gate=False)
    tracker._tracks["a"].p[2, 2] = math.inf                  # numba's solve refuses the infinite matrix itself
    assert not tracker.update(Report("a", 6.0, np.array([11.8, 0.0]), np.array([0.3, 0.0]), 5.0, 2.0))
    assert tracker.counters.not_finite == 3 and tracker.state("a")[0] == before[0]
    assert tracker.update(Report("b", 6.0, np.array([-20.0, 5.0]), None, 5.0, 2.0))    # the others go on
