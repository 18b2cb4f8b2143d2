import math
from dataclasses import replace

import numpy as np
import pytest

from companion.guidance.avoidance import min_separation_within_m
from companion.obstacle import Obstacle
from companion.pilot import ESCAPE_FAST_HYSTERESIS_MPS, GROWTH_LEAD_CAP_M, PilotMemory, PilotParams, pilot_step
from companion.settings import load_settings
from companion.vessel import load_vessel

_LOADED = load_settings()
# the paper's method (Algorithm 1's distance bands, eq. 9-11) and the velocity-obstacle one, explicitly
SETTINGS = replace(_LOADED, guidance=replace(_LOADED.guidance, method="paper", trigger="distance"))
PARAMS = PilotParams.build(SETTINGS, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
GOAL = np.array([40.0, 0.0])


def obstacle(pos, vel=(0.0, 0.0)):
    return Obstacle("x", np.array(pos, float), np.array(vel, float), 3.5, 2.0)


def test_that_free_water_gives_the_capped_direction_to_the_target():
    out, mem = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [], GOAL, 0.0)
    assert out.mode == "free" and out.avoidance is None
    assert np.allclose(out.chosen_vel_ned_mps, [SETTINGS.guidance.cruise_speed_mps, 0.0])
    assert out.omega_radps == SETTINGS.control.omega_free_radps
    assert mem.mode == "free" and mem.azimuth_rad.shape == (3,)


def test_that_an_obstacle_in_the_band_engages_the_qp_and_slows_the_approach():
    ob = obstacle((10.0, 0.0))             # Delta = 3 m: COLREGs band; static, so no role
    out, _ = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [ob], GOAL, 0.0)
    assert out.mode == "colregs" and out.avoidance is not None and out.avoidance.status == "optimal"
    g = SETTINGS.guidance
    assert out.chosen_vel_ned_mps[0] <= (3.0 - g.margin_colregs_m) / g.h_s + 1e-9
    assert out.omega_radps == SETTINGS.control.omega_near_radps


def test_that_the_emergency_band_uses_the_small_margin():
    ob = obstacle((8.0, 0.0))              # Delta = 1 m <= sigma
    out, _ = pilot_step(PARAMS, PilotMemory(), np.zeros(3), np.zeros(3), [ob], GOAL, 0.0)
    g = SETTINGS.guidance
    assert out.mode == "emergency"
    assert out.chosen_vel_ned_mps[0] == pytest.approx((1.0 - g.margin_emergency_m) / g.h_s, abs=1e-7)


def test_that_commands_stay_within_the_actuator_limits_and_match_the_allocation():
    out, _ = pilot_step(PARAMS, PilotMemory(), np.array([0.0, 0.0, math.pi]), np.array([0.3, 0.1, 0.2]),
                        [obstacle((9.0, 2.0), (-0.3, 0.0))], GOAL, 0.0)
    assert np.all(np.abs(out.tau_body) <= 2.0 + 1e-12)
    assert np.all(np.abs(out.allocation.force_n) <= 2.0 + 1e-9)
    assert np.all(np.abs(out.allocation.azimuth_rad) <= math.radians(35) + 1e-9)
    assert np.allclose(out.allocation.tau_achieved + out.allocation.residual, out.tau_body, atol=1e-9)


def test_that_the_step_does_not_mutate_its_inputs():
    eta, nu = np.array([1.0, 2.0, 0.3]), np.array([0.2, 0.0, 0.01])
    ob = obstacle((9.0, 2.0), (-0.3, 0.0))
    copies = eta.copy(), nu.copy(), ob.pos_ned_m.copy()
    pilot_step(PARAMS, PilotMemory(), eta, nu, [ob], GOAL, 0.0)
    assert np.array_equal(eta, copies[0]) and np.array_equal(nu, copies[1]) and np.array_equal(ob.pos_ned_m, copies[2])


def test_that_arrival_is_reported_within_epsilon():
    out, mem = pilot_step(PARAMS, PilotMemory(), np.array([39.7, 0.0, 0.0]), np.zeros(3), [], GOAL, 0.0)
    assert out.mode == "arrived" and mem.mode == "arrived"




NEW = replace(_LOADED, guidance=replace(_LOADED.guidance, method="velocity_obstacle", trigger="risk"))
NEW_PARAMS = PilotParams.build(NEW, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)


def run_steps(params, contact, n, eta=None, nu=None):
    """n steps against one constant-velocity contact with the hull frozen at eta (the pilot's
    decision only): the outputs."""
    eta = np.zeros(3) if eta is None else eta
    nu = np.array([0.4, 0.0, 0.0]) if nu is None else nu
    mem, outs = PilotMemory(), []
    for k in range(n):
        t = 0.1 * k
        ob = Obstacle(contact.ident, contact.pos_ned_m + contact.vel_ned_mps * t, contact.vel_ned_mps, 3.5, 2.0)
        out, mem = pilot_step(params, mem, eta, nu, [ob], GOAL, t)
        outs.append(out)
    return outs


def test_that_the_cone_qp_keeps_clear_of_a_track_disc_as_it_will_have_grown_h_later():
    # a contact (no role: stopped) nearly dead ahead, 4.5 m of disc separation, its disc growing 0.2 m/s with its
    # uncertainty (AIS between reports): eq. 9 with dR/dt is the row of the disc h_s later, R + h_s dR/dt
    # (companion.pilot._grown_discs); the cone bites, so the answer is on the grown disc's edge
    h = NEW.guidance.h_s
    def chosen(radius, growth):
        ob = Obstacle("x", np.array([12.0, 0.5]), np.zeros(2), radius, 2.0, 0.5, growth)
        out, _ = pilot_step(NEW_PARAMS, PilotMemory(), np.zeros(3), np.array([0.4, 0.0, 0.0]), [ob], GOAL, 0.0)
        assert out.mode in ("colregs", "emergency") and out.avoidance is not None
        return out.chosen_vel_ned_mps
    growth = 0.9 * GROWTH_LEAD_CAP_M / h        # under the cap
    grown, still, big = chosen(3.5, growth), chosen(3.5, 0.0), chosen(3.5 + growth * h, 0.0)
    np.testing.assert_allclose(grown, big, atol=1e-9)
    assert np.hypot(*(grown - still)) > 0.02    # the growth changes the answer (it did not before)
    # a fast-growing disc adds at most the cap (a report is due within seconds)
    np.testing.assert_allclose(chosen(3.5, 5.0), chosen(3.5 + GROWTH_LEAD_CAP_M, 0.0), atol=1e-9)


def test_that_a_fast_contact_enters_the_band_by_time_before_its_distance():
    # band time = escape time (10 s) + 15 s = 25 s; a contact faster than our top speed (0.55 m/s) enters
    # the band at the look-ahead's horizon, two band times (50 s), a slower one at one band time.
    # Own 0.4 m/s north (present and desired velocity alike).
    assert NEW_PARAMS.band_time_s == pytest.approx(NEW_PARAMS.envelope.escape_time_s + 15.0)
    band = NEW_PARAMS.band_time_s

    def first(pos, vel):
        return run_steps(NEW_PARAMS, Obstacle("mmsi:1", np.array(pos), np.array(vel), 3.5, 2.0), 1)[0]

    # 1.0 m/s from astern, closing at 0.6 m/s: separation 20 m (> d_CR), contact in 20 / 0.6 = 33 s
    out = first([-27.0, 0.0], [1.0, 0.0])
    assert out.mode == "colregs" and out.time_to_contact_s == pytest.approx(20.0 / 0.6)
    assert band < 20.0 / 0.6 < 2.0 * band
    out = first([-40.0, 0.0], [1.0, 0.0])                              # 33 / 0.6 = 55 s: beyond 2 band times
    assert out.mode == "free" and out.time_to_contact_s == pytest.approx(33.0 / 0.6) and 33.0 / 0.6 > 2.0 * band
    # 0.3 m/s head-on, slower than us, closing at 0.7 m/s: 33 s is outside the band, 23 s inside
    assert first([7.0 + 0.7 * 33.0, 0.0], [-0.3, 0.0]).mode == "free"
    assert first([7.0 + 0.7 * 23.0, 0.0], [-0.3, 0.0]).mode == "colregs"
    near = Obstacle("mmsi:1", np.array([-21.0, 0.0]), np.array([1.0, 0.0]), 3.5, 2.0)   # 14 / 0.6 = 23 s
    assert run_steps(NEW_PARAMS, near, 1)[0].mode == "colregs"
    assert run_steps(PARAMS, near, 1)[0].mode == "free"             # the paper's distance bands


def test_that_overtaken_by_a_faster_vessel_we_get_out_of_its_path_and_say_which_rule():
    fast = Obstacle("mmsi:1", np.array([-18.0, 0.5]), np.array([0.9, 0.0]), 3.5, 2.0)   # 11 m, 22 s
    outs = run_steps(NEW_PARAMS, fast, 3)
    out = outs[-1]
    assert out.roles["mmsi:1"] == "stand_on_acting"
    # the cone's answer would be caught within the look-ahead horizon: the look-ahead escape answers
    assert out.rules["mmsi:1"].startswith("17(b)/2(b): look-ahead escape")
    assert "(17(a)(ii): overtaken by a vessel faster than our top speed" in out.rules["mmsi:1"]
    assert abs(out.chosen_vel_ned_mps[1]) > 0.15 and not out.avoidance.fallback and not out.messages
    assert out.avoidance.status.startswith("escape(clear")
    # the paper method stands on: no sideways velocity, and no look-ahead
    paper = run_steps(PARAMS, fast, 3)[-1]
    assert abs(paper.chosen_vel_ned_mps[1]) < 0.05 and not (paper.avoidance and paper.avoidance.status.startswith("escape"))


def test_that_a_contact_once_faster_than_us_stays_so_for_the_look_ahead_down_to_the_hysteresis():
    # AIS speed noise of a contact near our top speed (0.55 m/s) switched the look-ahead on and off, each
    # switch a new course (fast-4-00930): once over the top speed, it counts as faster down to 0.1 m/s below
    assert ESCAPE_FAST_HYSTERESIS_MPS == pytest.approx(0.1)

    def statuses(speeds):
        mem, pos, out = PilotMemory(), np.array([-13.0, 0.5]), []
        for k, s in enumerate(speeds):   # 6 m of separation astern: the colregs band by distance throughout
            ob = Obstacle("mmsi:1", pos.copy(), np.array([s, 0.0]), 3.5, 2.0)
            o, mem = pilot_step(NEW_PARAMS, mem, np.zeros(3), np.array([0.4, 0.0, 0.0]), [ob], GOAL, 0.1 * k)
            out.append((o.mode, o.avoidance.status, mem.escape_fast))
            pos = pos + ob.vel_ned_mps * 0.1
        return out

    latched = statuses([0.9] * 3 + [0.5] * 3)
    assert all(m == "colregs" and st.startswith("escape(") and f == {"mmsi:1"} for m, st, f in latched)
    fresh = statuses([0.5] * 3)      # never over our top speed: the cone answers, no look-ahead
    assert all(m == "colregs" and not st.startswith("escape(") and not f for m, st, f in fresh)
    dropped = statuses([0.9] * 3 + [0.42] * 2)   # more than the hysteresis below: released
    assert all(not st.startswith("escape(") and not f for _, st, f in dropped[3:])


def test_that_no_safe_velocity_is_said_once_with_the_contact_and_the_reason():
    # 9.5 m astern at 1.1 m/s: no velocity within 0.55 m/s leaves its cone
    fast = Obstacle("mmsi:235012345", np.array([-9.5, 0.0]), np.array([1.1, 0.0]), 3.5, 2.0)
    outs = run_steps(NEW_PARAMS, fast, 3)
    assert outs[0].unavoidable == ("mmsi:235012345",) and outs[0].avoidance.fallback
    assert outs[0].messages == ("cannot clear MMSI 235012345: faster than top speed",)
    assert len(outs[0].messages[0]) <= 50                      # one STATUSTEXT
    assert outs[1].messages == () and outs[2].messages == ()   # said once
    assert outs[0].rules["mmsi:235012345"].startswith("2(b): no safe velocity")


def _fallback_step(stale, fresh, **guidance):
    """One pilot step from the origin at 0.4 m/s north against a stale track and a fresh contact, with guidance
    overrides: (output, the fresh contact's and the stale track's own disc separation over the band time)."""
    s = replace(NEW, guidance=replace(NEW.guidance, **guidance))
    params = PilotParams.build(s, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    out, _ = pilot_step(params, PilotMemory(), np.zeros(3), np.array([0.4, 0.0, 0.0]), [stale, fresh], GOAL, 0.0)
    V, T = out.chosen_vel_ned_mps, params.band_time_s
    own_disc = replace(stale, disc_radius_m=3.5, pos_sigma_m=0.0)
    return out, min_separation_within_m(np.zeros(2), V, fresh, 7.0, T), min_separation_within_m(
        np.zeros(2), V, own_disc, 7.0, T)


def test_that_the_max_cpa_fallback_weighs_a_stale_tracks_own_disc_not_its_uncertainty_margin():
    # A track 9.5 m off our starboard bow, unheard for a while: sigma 3 m, its disc R + 2 sigma = 9.5 m covers ours
    # now (the own discs are 2.5 m apart). A fresh contact crosses from port at 0.5 m/s. No velocity keeps the
    # enlarged disc clear. Ranked by enlarged discs, every velocity that does not close the phantom ties at its
    # overlap, and the answer runs into the fresh contact's path: fast-13-07156 in small. [guidance]
    # relax_uncertainty_margin ranks the tracks' own discs and keeps both of them clear. (max_cpa_weighs_all off,
    # to see this key alone: its ties to the next worst clear this case too, as they clear 07156 at +2.95 m.)
    k = NEW.tracking.disc_sigma_factor
    stale = Obstacle("mmsi:1", np.array([3.0, 9.0]), np.zeros(2), 3.5 + k * 3.0, 2.0, 3.0, 0.0)
    fresh = Obstacle("mmsi:2", np.array([0.0, -14.0]), np.array([0.0, 0.5]), 3.5, 2.0)

    def step(relax):
        return _fallback_step(stale, fresh, relax_uncertainty_margin=relax, max_cpa_weighs_all=False)

    out, fresh_sep, stale_sep = step(True)
    assert out.avoidance.fallback and out.avoidance.status.startswith("max_cpa")   # still no velocity for R + k sigma
    assert fresh_sep >= 0.0 and stale_sep >= 0.0                 # both own discs clear over the band time
    assert out.unavoidable == ()                                  # said only of a contact whose own disc is not kept
    old, old_fresh, old_stale = step(False)
    assert old.avoidance.status.startswith("max_cpa") and old_fresh < 0.0    # the old answer: into the fresh one
    assert min(fresh_sep, stale_sep) > min(old_fresh, old_stale) + 1.0


def test_that_the_max_cpa_fallback_weighs_a_contact_whose_cone_does_not_bite_the_desired_velocity():
    # The stale track dead abeam (own discs 2 m apart, its enlarged disc over ours) and a fresh contact head-on
    # 12 m ahead. Rule 14 turns U' to starboard, toward the stale track, so only the stale track's cone bites U'.
    # Weighing that one alone, the fallback stops dead (every velocity not closing it ties) and the head-on
    # contact runs into us; [guidance] max_cpa_weighs_all weighs both (ties to the next worst) and backs away.
    k = NEW.tracking.disc_sigma_factor
    stale = Obstacle("mmsi:1", np.array([0.0, 9.0]), np.zeros(2), 3.5 + k * 3.0, 2.0, 3.0, 0.0)
    fresh = Obstacle("mmsi:2", np.array([12.0, 0.0]), np.array([-0.3, 0.0]), 3.5, 2.0)

    out, fresh_sep, stale_sep = _fallback_step(stale, fresh, max_cpa_weighs_all=True)
    assert out.avoidance.fallback and fresh_sep >= 0.0 and stale_sep >= 0.0
    old, old_fresh, _ = _fallback_step(stale, fresh, max_cpa_weighs_all=False)
    assert np.allclose(old.chosen_vel_ned_mps, 0.0) and old_fresh < -2.0     # stopped in the head-on's path


def test_that_a_contact_no_velocity_clears_even_at_its_own_disc_keeps_the_max_cpa_answer():
    # faster than our top speed from astern, with an uncertainty margin: no velocity clears its own disc either
    k = NEW.tracking.disc_sigma_factor
    fast = Obstacle("mmsi:235012345", np.array([-10.5, 0.0]), np.array([1.1, 0.0]), 3.5 + k * 0.5, 2.0, 0.5, 0.0)
    out, _ = pilot_step(NEW_PARAMS, PilotMemory(), np.zeros(3), np.array([0.4, 0.0, 0.0]), [fast], GOAL, 0.0)
    assert out.avoidance.fallback and out.unavoidable == ("mmsi:235012345",)
    assert out.messages == ("cannot clear MMSI 235012345: faster than top speed",)


def test_that_the_velocity_obstacle_method_judges_a_contact_past_on_its_planned_motion():
    # head-on contact 12 m ahead coming south at 0.3 m/s; own planned motion U is north at 0.4 m/s (closing),
    # but the constraint has own backing south at 0.38 m/s, so on the measured velocities the range opens
    # (tcpa < 0: "past", no bias). Judged on the measured velocity, a pair whose velocities wobble toggled the
    # bias every step (fast-3-00851: two cooperating vessels side by side lost 0.35 m of separation to it).
    from companion.guidance.colregs import cpa
    from companion.pilot import plan_velocity
    contact = Obstacle("h", np.array([12.0, 0.3]), np.array([-0.3, 0.0]), 3.5, 2.0)
    backing = np.array([-0.38, 0.0])
    assert cpa(np.zeros(2), backing, contact.pos_ned_m, contact.vel_ned_mps)[1] < 0.0
    eta = np.zeros(3)
    new = plan_velocity(NEW_PARAMS, PilotMemory(), eta, backing, [contact], GOAL, 0.0)
    assert new.mode == "colregs" and new.roles["h"] == "head_on"
    turn = math.degrees(math.atan2(new.desired_vel_ned_mps[1], new.desired_vel_ned_mps[0]))
    assert turn >= NEW.colregs.min_alteration_deg - 1e-6          # starboard bias kept
    paper = plan_velocity(PARAMS, PilotMemory(), eta, backing, [contact], GOAL, 0.0)   # the paper's: measured
    np.testing.assert_allclose(paper.desired_vel_ned_mps, paper.target_vel_ned_mps)


def test_that_the_faster_mask_answers_every_contact_as_its_per_contact_test_does():
    from companion import pilot
    g = NEW_PARAMS.settings.guidance
    top, low = g.max_speed_mps, g.max_speed_mps - ESCAPE_FAST_HYSTERESIS_MPS
    rng = np.random.default_rng(11)
    fast_paths = 0
    for _ in range(3000):
        k = int(rng.integers(0, 6))
        speeds = [float(rng.choice([0.0, 0.3, low - 1e-12, low, low + 1e-12, top, top + 1e-9, 0.9, math.nan]))
                  for _ in range(k)]
        obs = [Obstacle(("zone:" if rng.random() < 0.2 else "mmsi:") + str(i), np.zeros(2), np.array([s, 0.0]), 3.5,
                        2.0) for i, s in enumerate(speeds)]
        latched = frozenset(ob.ident for ob in obs if rng.random() < 0.5)
        want = tuple(s > (low if ob.ident in latched else top) and not ob.ident.startswith("zone:")
                     for ob, s in zip(obs, speeds))
        vel = np.array([[s, 0.0] for s in speeds]).reshape(-1, 2)
        assert pilot._faster_mask(g, obs, vel, latched, speeds) == want
        assert pilot._faster_mask(g, obs, vel, latched) == want      # speeds from the velocities
        fast_paths += bool(speeds) and not math.isnan(speeds[0]) and max(speeds) <= low
    assert fast_paths > 300                                          # the shortcut was taken, and often


def test_that_a_plan_without_a_faster_contact_skips_the_look_ahead_with_its_first_answer(monkeypatch):
    from companion import pilot
    ob = Obstacle("mmsi:1", np.array([9.0, 1.0]), np.array([-0.3, 0.0]), 3.5, 2.0)
    plan = pilot.plan_velocity(NEW_PARAMS, PilotMemory(), np.zeros(3), np.array([0.3, 0.0]), [ob], GOAL, 0.0)
    assert plan.mode == "colregs" and plan.faster == (False,)
    cone = object()
    # its answer on such a plan, which pilot_step now takes without the call
    assert pilot._escape_faster(NEW_PARAMS, PilotMemory(), plan, np.zeros(3), np.zeros(2), cone, {}, ()) == (
        cone, {}, (), None, frozenset())
    calls = []
    real = pilot._escape_faster
    monkeypatch.setattr(pilot, "_escape_faster", lambda *a: calls.append(a) or real(*a))
    out, mem = pilot_step(NEW_PARAMS, PilotMemory(), np.zeros(3), np.array([0.3, 0.0, 0.0]), [ob], GOAL, 0.0)
    assert out.mode == "colregs" and not calls and mem.escape_vel is None and mem.escape_fast == frozenset()
    fast = Obstacle("mmsi:2", np.array([-12.0, 0.5]), np.array([0.9, 0.0]), 3.5, 2.0)
    pilot_step(NEW_PARAMS, PilotMemory(), np.zeros(3), np.array([0.3, 0.0, 0.0]), [fast], GOAL, 0.0)
    assert len(calls) == 1                                           # a faster contact: asked


def test_that_the_kept_via_point_leads_are_the_control_settings_leads():
    c = NEW_PARAMS.settings.control
    assert NEW_PARAMS.via_leads_s == (c.lead_s(c.omega_near_radps), c.lead_s(c.omega_free_radps))
    s = replace(SETTINGS, control=replace(SETTINGS.control, via_point_lead_s=0.7))
    p = PilotParams.build(s, load_vessel("cybership2"), disc_radius_m=3.5, hull_radius_m=2.0)
    assert p.via_leads_s == (0.7, 0.7)
