"""Guards of the hand-written hot paths: each against the library version, in the same run.

Three pieces of the per-tick path are written by hand instead of calling a library,
because the library call costs more than the work on inputs this small:

* the plant's scalar RK4 step (:func:`foldquad_sitl.rigid_body.rk4_step`), 1000 per
  simulated second — against the same RK4 on numpy arrays
  (:func:`foldquad.bench.plant.numpy_rk4_step`);
* the closed-form 3×3 / 4×4 inverses (:mod:`foldquad_core.small_linalg`) of the inertia and
  allocation matrix at each geometry refresh — against ``numpy.linalg.inv``;
* the MAVLink 2 framer (:class:`foldquad_core.hil.stream.MavlinkFramer`), every HIL message
  — against pymavlink's own ``MAVLink_message.pack`` and ``MAVLink.parse_buffer``;
* the motor-failure detector's expected thrusts
  (:func:`firmware_model.control.failure_detector.expected_motor_thrusts_mixed`, unsaturated), every
  100 Hz controller tick — against ``numpy.clip(M⁻¹ @ w)``; in numpy the detector cost
  as much as the attitude MPC.

Each case first checks that both give the same answer (the same state to 1e-12, the same
inverse to 1e-12 relative, the same bytes / the same messages), then times both
interleaved (``rounds`` alternating batches of ``calls`` calls; the median per call of each)
and prints ``library / hand-written``: how many times the hand-written path is cheaper.
A ratio at or below 1 means the reason to keep the hand-written code is gone, and the
command exits 1. ``foldquad bench hotpaths`` (in ``make bench``).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_model.control.failure_detector import allocation_inverse, expected_motor_thrusts_mixed
from foldquad_core.airframe import Airframe, formation_angles, load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.geometry import GeometryConstants, allocation_matrix, inertia_blended_kgm2
from foldquad_core.geo import HomePosition
from foldquad_core.hil import codec as hc
from foldquad_core.hil.stream import MavlinkFramer
from foldquad_core.mavlink2 import mavlink2
from foldquad_core.messages import ActuatorCommand, ActuatorStatus, ImuSample, StateEstimate
from foldquad.bench.plant import rk4_steps
from foldquad_core.finite import all_finite
from foldquad_core.small_linalg import inverse_3x3, inverse_4x4


def _interleaved_us(hand: Callable[[], object], library: Callable[[], object], calls: int,
                    rounds: int) -> tuple[float, float]:
    """Median µs per call of each, from ``rounds`` alternating batches of ``calls`` calls."""
    clock = time.perf_counter
    hand(), library()                       # warm caches and lazy imports
    th, tl = [], []
    for _ in range(rounds):
        t0 = clock()
        for _ in range(calls):
            hand()
        th.append((clock() - t0) / calls)
        t0 = clock()
        for _ in range(calls):
            library()
        tl.append((clock() - t0) / calls)
    return float(np.median(th)) * 1e6, float(np.median(tl)) * 1e6


def _hil_tick_messages() -> list[Any]:
    """One lockstep tick's messages: the SITL's four, a heartbeat, the controller's reply."""
    home = HomePosition(47.397742, 8.545594, 488.0)
    imu = ImuSample(1_000_000, np.array([0.1, 0.2, -9.8]), np.array([0.01, 0.02, 0.03]), 1013.2, 2.0)
    est = StateEstimate(1_000_000, np.array([0.1, 0.2, -2.0]), np.array([0.3, 0.0, -0.1]),
                        np.array([1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]))
    truth = hc.GroundTruth(1_000_000, est.position_ned_m, est.velocity_ned_m_s, est.quaternion_wxyz,
                           est.angular_velocity_frd_rad_s, np.array([0.0, 0.0, -9.8]))
    status = ActuatorStatus(1_000_000, np.full(4, 2.45), np.full(4, 0.785))
    cmd = ActuatorCommand(1_000_000, np.array([0.01, -0.02, 0.0]), 9.8, np.full(4, 0.785))
    return [hc.encode_odometry(est), hc.encode_actuator_status(status), hc.encode_ground_truth(truth, home),
            hc.encode_hil_sensor(imu), hc.encode_heartbeat(),
            hc.encode_actuator_controls(cmd, hc.HilLinkScaling((0.5, 0.5, 0.25), 24.0))]


def _case(name: str, hand_label: str, library_label: str, hand: Callable[[], object],
          library: Callable[[], object], agreement: str, calls: int, rounds: int, per: int = 1) -> dict:
    hand_us, lib_us = _interleaved_us(hand, library, calls, rounds)
    return {"name": name, "hand_written": hand_label, "library": library_label,
            "hand_us": hand_us / per, "library_us": lib_us / per, "ratio": lib_us / hand_us,
            "agreement": agreement}


def run_bench(json_output: bool = False, *, calls: int = 2000, rounds: int = 7,
              airframe: Airframe | None = None, quiet: bool = False) -> dict:
    """Check and time each hot path against its library version; print the ratios.

    Parameters
    ----------
    json_output : bool
        Print JSON instead of the table.
    calls, rounds : int
        Calls per timed batch, and alternating batches per side (median taken).
    airframe : Airframe, optional
        Default: the shipped airframe.
    quiet : bool
        Print nothing (tests).

    Returns
    -------
    dict
        ``cases``: per case ``hand_us``, ``library_us`` (per call; the framer per message),
        ``ratio`` (library / hand-written) and ``agreement``; ``all_faster`` (every ratio > 1).

    Raises
    ------
    AssertionError
        If a hand-written path and its library version disagree (then no timing matters).
    """
    af = airframe if airframe is not None else load_airframe()
    cases = []

    # -- RK4 -----------------------------------------------------------------------------
    scalar_rk4, numpy_rk4 = rk4_steps(af)
    err = float(np.max(np.abs(np.asarray(scalar_rk4()) - numpy_rk4())))
    assert err < 1e-12, f"scalar and numpy RK4 disagree by {err}"
    cases.append(_case("rigid-body RK4 step", "foldquad_sitl.rigid_body.rk4_step",
                       "numpy arrays (foldquad.bench.plant.numpy_rk4_step)", scalar_rk4, numpy_rk4,
                       f"max |state difference| {err:.1e}", calls, rounds))

    # -- small inverses (a mid-transition geometry: between the X and T formations) -------
    th = 0.5 * (formation_angles(af, af.formation_names[0]) + formation_angles(af, af.formation_names[-1]))
    inertia = inertia_blended_kgm2(th, af)
    alloc = allocation_matrix(th, af)
    for label, mat, inv in (("3x3 inverse (inertia)", inertia, inverse_3x3),
                            ("4x4 inverse (allocation)", alloc, inverse_4x4)):
        flat = tuple(float(v) for v in mat.ravel())
        ours = np.reshape(inv(flat), mat.shape)
        ref = np.linalg.inv(mat)
        rel = float(np.max(np.abs(ours - ref)) / np.max(np.abs(ref)))
        assert rel < 1e-12, f"{label}: closed form and numpy.linalg.inv disagree by {rel} relative"
        cases.append(_case(label, f"foldquad_core.small_linalg.{inv.__name__}", "numpy.linalg.inv",
                           lambda inv=inv, flat=flat: inv(flat), lambda mat=mat: np.linalg.inv(mat),
                           f"max relative difference {rel:.1e}", calls, rounds))

    # -- failure detector: expected motor thrusts (the arms of the mid-transition case) ----
    inv_m = allocation_inverse(th, GeometryConstants.from_airframe(af))
    inv_rows = tuple(tuple(float(v) for v in row) for row in inv_m)
    wrench = (af.mass_kg * GRAVITY_M_S2, (0.004, -0.003, 0.001))
    lo, hi = af.motor_thrust_min_n, af.motor_thrust_max_n

    def numpy_expected() -> np.ndarray:
        w = np.array([wrench[0], *wrench[1]])
        return np.clip(inv_m @ w, lo, hi)

    def scalar_expected() -> tuple[float, float, float, float]:
        # the detector's tick path: the unsaturated hover wrench takes the scalar branch
        return expected_motor_thrusts_mixed(wrench[0], wrench[1], inv_rows, alloc, lo, hi)

    exp_err = float(np.max(np.abs(np.asarray(scalar_expected()) - numpy_expected())))
    assert exp_err < 1e-12, f"scalar and numpy expected thrusts disagree by {exp_err}"
    cases.append(_case("motor-detector expected thrusts", "failure_detector.expected_motor_thrusts_mixed",
                       "numpy.clip(inv @ w)", scalar_expected, numpy_expected,
                       f"max |thrust difference| {exp_err:.1e} N", calls, rounds))

    # -- finite checks (an estimate's position, as the failsafes, observers and MPCs check it) --
    position = np.array([0.12, -0.03, -2.01])
    samples = (position, np.array([0.1, np.nan, 2.0]), np.array([np.inf, 0.0, 1.0]), np.zeros((2, 3)))
    agree = [all_finite(v) == bool(np.all(np.isfinite(v))) for v in samples]
    assert all(agree), f"all_finite and numpy.all(numpy.isfinite) disagree: {agree}"
    cases.append(_case("finite check (3-vector)", "foldquad_core.finite.all_finite", "numpy.all(numpy.isfinite(v))",
                       lambda: all_finite(position), lambda: bool(np.all(np.isfinite(position))),
                       f"same answer on {len(samples)} vectors (NaN, inf, 2-D)", calls, rounds))

    # -- MAVLink framer (per message, one tick's worth per call) --------------------------
    msgs = _hil_tick_messages()
    framer = MavlinkFramer(1, 1)
    mav = mavlink2.MAVLink(None, 1, 1)

    def pymavlink_pack() -> bytes:
        # what MAVLink.send does per message, minus the write: pack, then advance the sequence
        out = []
        for m in msgs:
            out.append(m.pack(mav))
            mav.seq = (mav.seq + 1) % 256
        return b"".join(out)

    ours_bytes = framer.encode_many(msgs)
    ref_bytes = pymavlink_pack()
    assert ours_bytes == ref_bytes, "framer and pymavlink encode different bytes"
    n = len(msgs)
    cases.append(_case("MAVLink 2 encode (per message)", "MavlinkFramer.encode_many",
                       "pymavlink MAVLink_message.pack", lambda: framer.encode_many(msgs), pymavlink_pack,
                       f"identical bytes ({len(ours_bytes)} B per tick)", max(1, calls // 4), rounds, per=n))
    rx, ref_parser = MavlinkFramer(), mavlink2.MAVLink(None)
    got = rx.feed(ref_bytes)
    want = ref_parser.parse_buffer(ref_bytes)
    assert [bytes(m.get_msgbuf()) for m in got] == [bytes(m.get_msgbuf()) for m in want], \
        "framer and pymavlink parse different messages"
    cases.append(_case("MAVLink 2 parse (per message)", "MavlinkFramer.feed", "pymavlink MAVLink.parse_buffer",
                       lambda: rx.feed(ref_bytes), lambda: ref_parser.parse_buffer(ref_bytes),
                       f"same {len(got)} messages", max(1, calls // 4), rounds, per=n))

    result = {"calls": calls, "rounds": rounds, "cases": cases,
              "all_faster": all(c["ratio"] > 1.0 for c in cases)}
    if not quiet:
        print(json.dumps(result, indent=2) if json_output else format_report(result))
    return result


def format_report(r: dict) -> str:
    """The table ``foldquad bench hotpaths`` prints."""
    lines = [f"hand-written hot paths vs their library versions (same run, median of {r['rounds']} "
             f"interleaved batches of {r['calls']} calls)",
             f"{'hot path':32s} {'hand-written':>12s} {'library':>10s} {'library/hand':>13s}  agreement"]
    for c in r["cases"]:
        lines.append(f"{c['name']:32s} {c['hand_us']:9.2f} us {c['library_us']:7.2f} us "
                     f"{c['ratio']:12.2f}x  {c['agreement']}")
        lines.append(f"{'':32s} {c['hand_written']}  vs  {c['library']}")
    lines.append("every hand-written path is cheaper: " + ("yes" if r["all_faster"] else
                                                          "NO - the library version is as fast; drop the copy"))
    return "\n".join(lines)


__all__ = ["format_report", "run_bench"]
