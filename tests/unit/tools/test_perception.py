"""Noisy AIS perception: noise statistics, loss rate, latency, intervals, determinism."""

import math

import numpy as np
import pytest

from companion.tracking import TrackingSettings
from sim_bridge.world import ShipState, WorldState
from tools.perception import NoisyAis, PerceptionSettings

DT = 0.1
COURSE = math.radians(30.0)
SPEED = 0.3
V = SPEED * np.array([math.cos(COURSE), math.sin(COURSE)])
P0 = np.array([10.0, -5.0])


def world_at(t):
    """A receiver 'own' at rest and a transmitter 'tx' at constant velocity V from P0."""
    own = ShipState("own", np.array([0.0, 0.0, 0.0]), np.zeros(3), True, 3.5, 2.0)
    tx = ShipState("tx", np.array([*(P0 + V * t), COURSE]), np.array([SPEED, 0.0, 0.0]), False, 3.5, 2.0)
    return WorldState(t, (own, tx))


def drive(settings, seconds, tracking=TrackingSettings(), dt=DT):
    per = NoisyAis(settings, tracking)
    per.keep_reports = True
    seen = []
    for k in range(int(round(seconds / dt)) + 1):
        t = k * dt
        seen.append(per.obstacles(world_at(t), "own", t))
    return per, seen


def test_that_report_noise_has_the_configured_position_and_course_sigma():
    s = PerceptionSettings(interval_s=(0.5, 0.5), pos_sigma_m=2.0, cog_sigma_deg=3.0, sog_sigma_mps=0.05, seed=3)
    per, _ = drive(s, 2000.0, dt=0.5)
    reps = [r for _, _, r in per.reports]
    assert len(reps) == pytest.approx(4000, abs=2)
    err = np.array([r.pos_ned_m - (P0 + V * r.t_s) for r in reps])
    assert np.abs(err.mean(axis=0)).max() < 0.1                      # 2 / sqrt(4000) = 0.03 per axis
    assert err.std(axis=0) == pytest.approx([2.0, 2.0], rel=0.05)
    cog = np.array([math.atan2(r.vel_ned_mps[1], r.vel_ned_mps[0]) for r in reps])
    assert np.degrees(np.std(cog - COURSE)) == pytest.approx(3.0, rel=0.05)
    sog = np.hypot(*np.array([r.vel_ned_mps for r in reps]).T)
    assert np.std(sog) == pytest.approx(0.05, rel=0.05)
    assert reps[0].pos_sigma_m == 2.0


def test_that_reports_are_lost_at_the_configured_rate():
    s = PerceptionSettings(interval_s=(0.5, 0.5), loss_probability=0.2, seed=4)
    per, _ = drive(s, 1000.0, dt=0.5)
    c = per.counters
    assert c.sent == pytest.approx(2000, abs=2)
    assert c.lost / c.sent == pytest.approx(0.2, abs=0.03)           # binomial sd 0.009
    assert c.delivered == c.sent - c.lost


def test_that_reports_arrive_after_the_latency_stamped_with_the_true_time():
    s = PerceptionSettings(interval_s=(2.0, 10.0), latency_s=1.0, seed=5)
    per, seen = drive(s, 600.0)
    for _, delivered_at, r in per.reports:
        assert 1.0 - 1e-9 <= delivered_at - r.t_s < 1.0 + DT
        assert r.pos_ned_m == pytest.approx(P0 + V * r.t_s)         # noise-free: the true state at its stamp
    first = per.reports[0][1]
    assert all(not obs for t_obs, obs in zip(np.arange(len(seen)) * DT, seen) if t_obs < first - 1e-9)


def test_that_random_intervals_stay_within_bounds_with_the_uniform_mean():
    s = PerceptionSettings(interval_s=(2.0, 10.0), seed=6)
    per, _ = drive(s, 3000.0, dt=0.5)
    t = np.array([r.t_s for _, _, r in per.reports])
    gaps = np.diff(t)
    assert gaps.min() >= 2.0 - 0.5 - 1e-9 and gaps.max() <= 10.0 + 0.5 + 1e-9   # taken on the 0.5 s clock
    assert gaps.mean() == pytest.approx(6.0, rel=0.1)


def test_that_the_tracker_output_follows_the_true_contact_without_noise():
    s = PerceptionSettings(interval_s=(1.0, 1.0), seed=7)
    _, seen = drive(s, 60.0)
    [ob] = seen[-1]
    assert ob.ident == "tx"
    assert ob.pos_ned_m == pytest.approx(P0 + V * 60.0, abs=0.05)
    assert ob.vel_ned_mps == pytest.approx(V, abs=0.01)
    assert ob.disc_radius_m >= 3.5


def test_that_the_same_seed_gives_the_same_reports_and_another_seed_does_not():
    s = PerceptionSettings(pos_sigma_m=2.0, cog_sigma_deg=3.0, loss_probability=0.2, latency_s=1.0, seed=8)
    a, _ = drive(s, 120.0)
    b, _ = drive(s, 120.0)
    c, _ = drive(PerceptionSettings(pos_sigma_m=2.0, cog_sigma_deg=3.0, loss_probability=0.2, latency_s=1.0,
                                    seed=9), 120.0)
    pa = [tuple(r.pos_ned_m) for _, _, r in a.reports]
    assert pa == [tuple(r.pos_ned_m) for _, _, r in b.reports]
    assert pa != [tuple(r.pos_ned_m) for _, _, r in c.reports]


@pytest.mark.parametrize("kw", [{"interval_s": (0.0, 1.0)}, {"interval_s": (3.0, 2.0)}, {"loss_probability": 1.0},
                                {"pos_sigma_m": -1.0}, {"latency_s": -0.1}])
def test_that_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        PerceptionSettings(**kw)


@pytest.mark.parametrize("hold_band_m,start_m,held", [(12.0, 10.0, True), (None, 10.0, False), (12.0, 60.0, False)])
def test_that_a_silent_contact_inside_the_band_is_held_as_the_node_holds_it(hold_band_m, start_m, held):
    # the contact (at rest) falls silent at t = 5 s; the node (companion.node.loop) keeps one within
    # d_CR + hysteresis of us (its disc grows with the silence: 60 m off stays out) up to lost_hold_max_s
    # (120 s) instead of dropping it at expiry_s (30 s)
    tracking = TrackingSettings()
    per = NoisyAis(PerceptionSettings(interval_s=(1.0, 1.0), seed=9), tracking, hold_band_m=hold_band_m)
    own = ShipState("own", np.zeros(3), np.zeros(3), True, 3.5, 2.0)
    tx = ShipState("tx", np.array([start_m, 0.0, 0.0]), np.zeros(3), False, 3.5, 2.0)
    present = {}
    for k in range(int(round(140.0 / 0.5)) + 1):
        t = 0.5 * k
        ships = (own, tx) if t <= 5.0 else (own,)
        present[t] = [ob.ident for ob in per.obstacles(WorldState(t, ships), "own", t)] == ["tx"]
    last_report_s = max(t for t in present if t <= 5.0)
    assert present[5.0] and present[last_report_s + tracking.expiry_s - 1.0]
    assert present[last_report_s + tracking.expiry_s + 1.0] is held
    assert present[last_report_s + tracking.lost_hold_max_s - 1.0] is held
    assert not present[last_report_s + tracking.lost_hold_max_s + 1.0]


def test_that_a_warm_up_gives_reports_before_the_start_along_the_start_velocity_held_backwards():
    s = PerceptionSettings(interval_s=(2.0, 2.0), warmup_s=30.0, seed=11)
    per, seen = drive(s, 1.0)
    early = [r for _, _, r in per.reports if r.t_s < 0.0]
    assert len(early) == 15                                            # 30 s at one per 2 s, none lost
    for r in early:                                                    # where tx was, had it held V
        np.testing.assert_allclose(r.pos_ned_m, P0 + V * r.t_s, atol=1e-12)
    assert seen[0] and np.allclose(seen[0][0].vel_ned_mps, V, atol=1e-6)   # tracked, with its velocity, at t = 0
    cold, cold_seen = drive(PerceptionSettings(interval_s=(2.0, 2.0), seed=11), 1.0)
    assert not cold_seen[0] and all(r.t_s >= 0.0 for _, _, r in cold.reports)   # without: unknown at the start

