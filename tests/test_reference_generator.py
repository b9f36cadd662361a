"""Waypoint reference generator: profile, segments, speeds, holds, acceptance, replacement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.control.reference_generator import (
    ReferenceGenerator,
    Waypoint,
    advance_profile,
    load_reference_generator_tuning,
    profile_preview,
)
from foldquad_core.config import ConfigError

TS = 0.1
N = 20


def make(speed=1.0, acc=1.0, stop_at_waypoints=True) -> ReferenceGenerator:
    return ReferenceGenerator(speed, N, TS, acc, stop_at_waypoints)


def run_profile(length, vmax, a, dt, t_end, s0=0.0, v0=0.0):
    s, v = s0, v0
    ss, vs = [s], [v]
    for _ in range(int(round(t_end / dt))):
        s, v = advance_profile(s, v, length, vmax, a, dt)
        ss.append(s)
        vs.append(v)
    return np.array(ss), np.array(vs)


# ---------------------------------------------------------------------------------------
# Along-path profile
# ---------------------------------------------------------------------------------------
def test_trapezoid_profile_time_speed_and_acceleration_bounds():
    # GIVEN a 4 m segment at 1 m/s, 1 m/s^2: trapezoid time L/v + v/a = 5 s
    dt = 0.01
    s, v = run_profile(4.0, 1.0, 1.0, dt, 7.0)
    arrive = np.argmax(s >= 4.0) * dt
    assert arrive == pytest.approx(5.0, abs=dt + 1e-9)        # one sample of resolution
    assert s[-1] == 4.0 and v[-1] == 0.0                      # ends exactly, at rest
    assert np.all(v <= 1.0 + 1e-12) and np.all(np.diff(s) >= 0)
    # acceleration within the bound (1e-9: round-off of the phase switching times)
    assert np.all(np.abs(np.diff(v)) / dt <= 1.0 + 1e-9)
    # and it never passes the end
    assert s.max() == 4.0


def test_short_segment_gives_triangle_profile():
    # GIVEN 0.5 m at up to 1 m/s, 1 m/s^2: peak sqrt(a L) = 0.707 m/s, time 2 sqrt(L/a)
    dt = 0.001
    s, v = run_profile(0.5, 1.0, 1.0, dt, 2.0)
    assert v.max() == pytest.approx(math.sqrt(0.5), abs=2e-3)     # sampled peak
    assert np.argmax(s >= 0.5) * dt == pytest.approx(2 * math.sqrt(0.5), abs=2e-3)


def test_profile_is_exact_whatever_the_step():
    # One 2.37 s step equals 237 steps of 10 ms (piecewise-analytic, no integration error)
    one = advance_profile(0.0, 0.3, 4.0, 1.2, 0.8, 2.37)
    s, v = run_profile(4.0, 1.2, 0.8, 0.01, 2.37, 0.0, 0.3)
    assert one == pytest.approx((s[-1], v[-1]), abs=1e-9)


def test_too_fast_for_the_remaining_distance_stops_exactly_at_the_end():
    # GIVEN 2 m/s with only 0.5 m left at 1 m/s^2 (needs 2 m to stop)
    s, v = run_profile(0.5, 1.0, 1.0, 0.01, 1.0, 0.0, 2.0)
    assert s.max() == 0.5 and v[-1] == 0.0
    # it brakes at the rate that stops exactly there: v^2 / (2 d) = 4 m/s^2
    assert np.abs(np.diff(v)[:20]).max() / 0.01 == pytest.approx(4.0, rel=1e-6)


def test_above_new_max_speed_decelerates_at_bound():
    s, v = run_profile(100.0, 1.0, 0.5, 0.1, 4.0, 0.0, 2.0)
    np.testing.assert_allclose(v[1:11], 2.0 - 0.05 * np.arange(1, 11), atol=1e-12)
    assert v[-1] == pytest.approx(1.0)


def test_profile_preview_samples_match_advance():
    ds, vs = profile_preview(0.2, 0.5, 3.0, 1.0, 1.0, TS, N + 1)
    s, v = 0.2, 0.5
    for k in range(N + 1):
        assert (ds[k], vs[k]) == pytest.approx((s, v), abs=1e-12)
        s, v = advance_profile(s, v, 3.0, 1.0, 1.0, TS)


# ---------------------------------------------------------------------------------------
# Generator
# ---------------------------------------------------------------------------------------
def test_window_shape_and_straight_segment():
    gen = make()
    gen.set_waypoints([Waypoint((3.0, 4.0, -2.0))])
    w = gen.update(0.0, np.zeros(3))
    assert w.positions_ned_m.shape == (N + 1, 3) and w.velocities_ned_m_s.shape == (N + 1, 3)
    assert w.active_index == 0 and not w.finished and not w.holding and w.valid
    # every sample lies on the line from the start (origin) to the waypoint, velocity along it
    d = np.array([3.0, 4.0, -2.0]) / np.linalg.norm([3.0, 4.0, -2.0])
    np.testing.assert_allclose(np.cross(w.positions_ned_m, d), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(w.velocities_ned_m_s, d), 0.0, atol=1e-12)
    assert np.all(w.velocities_ned_m_s @ d >= 0)
    # starting at rest, accelerating at 1 m/s^2: 1 m/s after 1 s (sample 10)
    assert np.linalg.norm(w.velocities_ned_m_s[10]) == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(w.velocities_ned_m_s[20]) == pytest.approx(1.0, abs=1e-9)


def test_window_is_consistent_with_later_windows():
    # The preview at t predicts the reference at t + k Ts exactly (same profile).
    gen = make()
    gen.set_waypoints([Waypoint((5.0, 0.0, 0.0))])
    w0 = gen.update(0.0, np.zeros(3))
    for k in range(1, 8):
        wk = gen.update(k * TS, np.zeros(3))     # vehicle far away: still this segment
        np.testing.assert_allclose(wk.positions_ned_m[0], w0.positions_ned_m[k], atol=1e-12)
        np.testing.assert_allclose(wk.velocities_ned_m_s[0], w0.velocities_ned_m_s[k],
                                   atol=1e-12)


def follow(gen, t_end, start=(0.0, 0.0, 0.0), lag=1, t0=0.0):
    """A vehicle that sits on the reference `lag` samples late; returns the event log."""
    pos = np.asarray(start, float)
    log = []
    hist = []
    k = 0
    while t0 + k * TS <= t_end + 1e-9:
        t = t0 + k * TS
        w = gen.update(t, pos)
        log.append((t, w))
        hist.append(w.positions_ned_m[0].copy())
        pos = hist[max(0, len(hist) - lag)]
        k += 1
    return log


def test_speeds_per_waypoint_and_cruise():
    gen = make(speed=1.0, acc=2.0)
    gen.set_waypoints([Waypoint((10.0, 0.0, 0.0), speed_m_s=2.5), Waypoint((10.0, 10.0, 0.0))])
    log = follow(gen, 20.0)
    speeds0 = [np.linalg.norm(w.velocities_ned_m_s[0]) for t, w in log if w.active_index == 0]
    speeds1 = [np.linalg.norm(w.velocities_ned_m_s[0]) for t, w in log if w.active_index == 1]
    assert max(speeds0) == pytest.approx(2.5, abs=1e-9)    # waypoint speed
    assert max(speeds1) == pytest.approx(1.0, abs=1e-9)    # cruise speed
    # changing the cruise speed mid-segment takes effect with bounded deceleration
    gen.set_cruise_speed(0.4)
    gen.set_waypoints([Waypoint((10.0, 30.0, 0.0))])
    log = follow(gen, 40.0, start=log[-1][1].positions_ned_m[0], t0=20.1)
    assert max(np.linalg.norm(w.velocities_ned_m_s[0]) for _, w in log) == pytest.approx(0.4)


def test_hold_time_starts_when_within_acceptance_radius():
    gen = make()
    gen.set_waypoints([Waypoint((2.0, 0.0, 0.0), hold_time_s=1.5, acceptance_radius_m=0.1),
                       Waypoint((2.0, 2.0, 0.0), hold_time_s=0.0)])
    reached_t = None
    switched_t = None
    for t, w in follow(gen, 12.0):
        if 0 in w.newly_reached:
            assert reached_t is None            # reported once only
            reached_t = t
            assert w.active_index == 0 and w.hold_remaining_s == pytest.approx(1.5)
        if switched_t is None and w.active_index == 1:
            switched_t = t
        if reached_t is not None and switched_t is None:
            # during the hold the whole window stays at the waypoint
            np.testing.assert_allclose(w.positions_ned_m[-1], (2.0, 0.0, 0.0), atol=1e-12)
    # the 2 m trapezoid takes 3 s; the vehicle (one sample late) enters 0.1 m just before
    assert 2.4 <= reached_t <= 3.2
    assert switched_t - reached_t == pytest.approx(1.5, abs=1e-9)


def test_acceptance_radius_decides_reaching():
    gen = make(stop_at_waypoints=False)   # advance on the acceptance radius alone
    gen.set_waypoints([Waypoint((0.0, 0.0, 0.0), acceptance_radius_m=0.1)])
    gen.update(0.0, np.array([0.15, 0.0, 0.0]))       # anchors the reference at 0.15 m
    w = gen.update(0.1, np.array([0.15, 0.0, 0.0]))
    assert w.newly_reached == () and w.active_index == 0
    w = gen.update(0.2, np.array([0.0, 0.09, 0.0]))
    assert w.newly_reached == (0,) and w.finished and w.active_index is None


def test_large_acceptance_radius_advances_early_without_reference_jump():
    gen = make(stop_at_waypoints=False)   # advance on the acceptance radius alone
    gen.set_waypoints([Waypoint((4.0, 0.0, 0.0), acceptance_radius_m=1.5),
                       Waypoint((4.0, 4.0, 0.0))])
    log = follow(gen, 15.0)
    ref0 = np.array([w.positions_ned_m[0] for _, w in log])
    t_switch = next(t for t, w in log if w.active_index == 1)
    assert t_switch < 4.5                                # well before the 5 s arrival
    # the reference moves continuously: at most v_max * Ts per sample
    assert np.linalg.norm(np.diff(ref0, axis=0), axis=1).max() <= 1.0 * TS + 1e-9


def test_several_waypoints_reached_in_one_update():
    gen = make(stop_at_waypoints=False)   # advance on the acceptance radius alone
    gen.set_waypoints([Waypoint((0.0, 0.0, 0.0)), Waypoint((0.05, 0.0, 0.0)),
                       Waypoint((3.0, 0.0, 0.0))])
    w = gen.update(0.0, np.zeros(3))
    assert w.newly_reached == (0, 1) and w.active_index == 2


def test_finished_holds_last_waypoint():
    gen = make()
    gen.set_waypoints([Waypoint((1.0, 0.0, -1.0), hold_time_s=0.5)])
    log = follow(gen, 8.0)
    t_fin = next(t for t, w in log if w.finished)
    assert all(w.finished for t, w in log if t >= t_fin)
    last = log[-1][1]
    assert last.active_index is None
    np.testing.assert_allclose(last.positions_ned_m, np.tile((1.0, 0.0, -1.0), (N + 1, 1)))
    np.testing.assert_allclose(last.velocities_ned_m_s, 0.0)


def test_replacing_waypoints_mid_flight_keeps_reference_continuous():
    gen = make()
    gen.set_waypoints([Waypoint((10.0, 0.0, 0.0))])
    log = follow(gen, 3.0)
    before = log[-1][1]
    gen.set_waypoints([Waypoint((5.0, 5.0, 0.0), hold_time_s=1.0)])
    after = gen.update(3.1, before.positions_ned_m[0])
    assert after.active_index == 0 and after.newly_reached == ()
    # new segment starts where the reference was (it advanced one sample of <= 1 m/s)
    assert np.linalg.norm(after.positions_ned_m[0] - before.positions_ned_m[0]) <= 0.1 + 1e-9
    d = np.array([5.0, 5.0, 0.0]) - after.positions_ned_m[0]
    d /= np.linalg.norm(d)
    np.testing.assert_allclose(np.cross(after.velocities_ned_m_s[1:], d), 0.0, atol=1e-9)
    # and it keeps the speed component along the new direction (1 m/s x cos(angle))
    v_old = before.velocities_ned_m_s[0]
    assert np.linalg.norm(after.velocities_ned_m_s[0]) == pytest.approx(
        max(0.0, v_old @ d), abs=0.1 * 1.0 + 1e-9)   # plus at most one Ts of acceleration
    # replacing with an empty list holds the current reference position
    gen.set_waypoints([])
    w = gen.update(3.2, after.positions_ned_m[0])
    assert w.holding and w.active_index is None


def test_hold_at_goes_to_position_and_holds():
    gen = make()
    gen.set_waypoints([Waypoint((10.0, 0.0, 0.0))])
    log = follow(gen, 3.0)
    gen.hold_at((2.0, 1.0, -1.0))
    log = follow(gen, 15.0, start=log[-1][1].positions_ned_m[0], t0=3.1)
    w = log[-1][1]
    assert w.holding and w.active_index is None and not w.finished
    np.testing.assert_allclose(w.positions_ned_m, np.tile((2.0, 1.0, -1.0), (N + 1, 1)),
                               atol=1e-12)
    # resuming waypoints after a hold works
    gen.set_waypoints([Waypoint((2.0, 1.0, -1.0))])
    assert gen.update(15.2, np.array([2.0, 1.0, -1.0])).newly_reached == (0,)


def test_hold_at_none_stops_smoothly_ahead():
    # GIVEN cruising at 1 m/s north (a = 1 m/s^2), a stop: hold 0.5 m ahead, no velocity step
    gen = make()
    gen.set_waypoints([Waypoint((20.0, 0.0, 0.0))])
    log = follow(gen, 4.0)
    before = log[-1][1]
    assert np.linalg.norm(before.velocities_ned_m_s[0]) == pytest.approx(1.0)
    gen.hold_at(None)
    log = follow(gen, 8.0, start=before.positions_ned_m[0], t0=4.1)
    v = np.array([np.linalg.norm(w.velocities_ned_m_s[0]) for _, w in log])
    assert np.all(np.abs(np.diff(np.concatenate([[1.0], v]))) <= 1.0 * TS + 1e-9)
    np.testing.assert_allclose(log[-1][1].positions_ned_m[0],
                               before.positions_ned_m[0] + (0.5, 0.0, 0.0), atol=1e-9)
    assert log[-1][1].holding


def test_idle_generator_holds_first_measured_position():
    gen = make()
    w = gen.update(0.0, np.array([np.nan, 0.0, 0.0]))
    assert not w.valid and np.all(np.isnan(w.positions_ned_m))
    w = gen.update(0.1, np.array([1.0, 2.0, -0.5]))
    assert w.valid and w.holding
    np.testing.assert_allclose(w.positions_ned_m, np.tile((1.0, 2.0, -0.5), (N + 1, 1)))
    np.testing.assert_allclose(w.velocities_ned_m_s, 0.0)


def test_nan_position_and_backwards_time_do_not_raise_or_advance():
    gen = make()
    gen.set_waypoints([Waypoint((0.0, 0.0, 0.0)), Waypoint((1.0, 0.0, 0.0))])
    gen.update(1.0, np.array([3.0, 0.0, 0.0]))
    w = gen.update(1.1, np.array([np.nan] * 3))
    assert w.newly_reached == () and w.active_index == 0
    r1 = w.positions_ned_m[0].copy()
    w = gen.update(0.5, np.array([3.0, 0.0, 0.0]))      # time went backwards: no motion
    np.testing.assert_allclose(w.positions_ned_m[0], r1)


@pytest.mark.parametrize("kwargs", [dict(position_ned_m=(0, 0)), dict(position_ned_m=(0, 0, math.nan)),
                                    dict(position_ned_m=(0, 0, 0), hold_time_s=-1),
                                    dict(position_ned_m=(0, 0, 0), acceptance_radius_m=0),
                                    dict(position_ned_m=(0, 0, 0), speed_m_s=0.0)])
def test_waypoint_validation(kwargs):
    with pytest.raises(ValueError):
        Waypoint(**kwargs)


def test_generator_argument_validation():
    with pytest.raises(ConfigError):
        ReferenceGenerator(0.0, N, TS)
    with pytest.raises(ValueError):
        make().set_waypoints([Waypoint((0, 0, 0))], active_index=3)


def test_tuning_loader(tmp_path):
    t = load_reference_generator_tuning()
    # the shipped values (configs/tuning/position_mpc.yaml)
    assert t.cruise_speed_m_s == 1.0 and t.max_acceleration_m_s2 == 0.25 and t.stop_at_waypoints
    p = tmp_path / "bad.yaml"
    p.write_text("reference_generator:\n  cruise_speed_m_s: -2\n")
    with pytest.raises(ConfigError, match="cruise_speed_m_s"):
        load_reference_generator_tuning(p)


def test_stop_at_waypoints_keeps_reference_velocity_continuous_at_corners():
    # GIVEN a 90 deg corner flown at 1 m/s with a 0.5 m acceptance radius
    gen = make()
    gen.set_waypoints([Waypoint((4.0, 0.0, 0.0), acceptance_radius_m=0.5),
                       Waypoint((4.0, 4.0, 0.0))])
    log = follow(gen, 15.0)
    vel0 = np.array([w.velocities_ned_m_s[0] for _, w in log])
    # THEN the reference velocity never jumps by more than a_max * Ts between samples
    # (1 m/s^2 * 0.1 s; 1e-9 for rounding): it stops at the corner before turning
    assert np.linalg.norm(np.diff(vel0, axis=0), axis=1).max() <= 1.0 * TS + 1e-9
    assert log[-1][1].finished
