"""The MPC cascade: position MPC (10 Hz) → attitude MPC (100 Hz), one :class:`ControlLaw`.

The paper's scheme (``paper`` in the registry, :mod:`firmware_model.control.controllers`)
and this project's ``default`` are both this class: a preset is data — which parts of
the cascade are on and with which tuning (:class:`CascadeParts`, ``configs/tuning/controller.yaml``)
— not a fork of the code. With every part off the cascade is the paper's, tick for tick.

In ``switching`` mode the attitude model is swapped when a formation is commanded (the
paper's switching signal); in ``lpv`` mode the attitude MPC schedules its model on the
measured arm angles every tick.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import GeometryConstants, geometry_snapshot_scalar
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.tunables import tunable, validate
from firmware_model.control.attitude_mpc import AttitudeMpc
from firmware_model.control.disturbance_observer import (AccelerationDisturbanceObserver, TorqueDisturbanceObserver,
                                                         handover_time_constant_s)
from firmware_model.control.control_law import ControlInput, ControlOutput
from firmware_model.control import delay_predictor as dp
from firmware_model.control.morph_preview import MorphPreview
from firmware_model.control.position_mpc import PositionMpc, continuous_position_model
from firmware_model.control.rate_filter import RateFilter

#: :class:`firmware_model.control.flight_controller.ControllerTuning` (not imported here:
#: flight_controller imports the registry, which imports this module).
ControllerTuning = Any


@dataclass(frozen=True)
class CascadeParts:
    """Which additions to the paper's cascade are on (each its own switch), with their tuning.

    With every switch off the cascade is the paper's scheme exactly (``paper`` always flies
    so; ``presets.default`` of ``configs/tuning/controller.yaml`` sets ``default``'s). The
    MAVLink parameters change ``default``'s parts (they act while ``default`` flies).
    """

    position_observer: int = tunable(0, unit="", min=0, max=1, param="MPC_DOB_EN",
                                     description="offset-free position: external-acceleration observer (1 on)")
    position_observer_noise_m_s2: float = tunable(
        0.15, unit="m/s^2/sqrt(s)", min=0.001, max=100.0, min_exclusive=False, param="MPC_DOB_Q",
        description="random-walk density of the estimated external acceleration (faster, noisier)")
    position_observer_limit_m_s2: float = tunable(3.0, unit="m/s^2", min=0.0, max=9.0, param="MPC_DOB_LIM",
                                                  description="bound of each external-acceleration component")
    position_observer_accel_noise_m_s2: float = tunable(0.2, unit="m/s^2", min=1e-4, max=100.0,
                                                        description="unmodelled acceleration noise of the observer")
    position_observer_position_noise_m: float = tunable(0.002, unit="m", min=1e-5, max=10.0,
                                                        description="position noise of the estimate (observer)")
    position_observer_velocity_noise_m_s: float = tunable(0.005, unit="m/s", min=1e-5, max=10.0,
                                                          description="velocity noise of the estimate (observer)")
    observer_mode_reset: int = tunable(0, unit="", min=0, max=1, param="MPC_DOB_RST",
                                       description="the disturbance estimates restart on every flight-mode change "
                                                   "(1) or on arming only (0)")
    airborne_height_m: float = tunable(0.3, unit="m", min=0.0, max=10.0,
                                       description="the observers learn once this far above the arming height")
    torque_observer: int = tunable(0, unit="", min=0, max=1, param="MPC_TOB_EN",
                                   description="offset-free attitude: external-torque observer (1 on)")
    torque_observer_noise_nm: float = tunable(0.05, unit="N m/sqrt(s)", min=1e-5, max=10.0, param="MPC_TOB_Q",
                                              description="random-walk density of the estimated external torque")
    torque_observer_limit_nm: float = tunable(0.08, unit="N m", min=0.0, max=1.0, param="MPC_TOB_LIM",
                                              description="bound of each external-torque component")
    torque_observer_rate_noise_rad_s: float = tunable(0.005, unit="rad/s", min=1e-6, max=10.0,
                                                      description="Euler-rate noise of the estimate (observer)")
    torque_observer_alpha_noise_rad_s2: float = tunable(0.5, unit="rad/s^2", min=1e-6, max=1000.0,
                                                        description="unmodelled angular acceleration (observer)")

    torque_observer_time_constant_s: float = tunable(
        0.0, unit="s", min=0.0, max=5.0, param="MPC_TOB_TAU",
        description="low-pass of the external torque handed to the attitude MPC, floor of max(tau, k L) (0 = none)")
    position_observer_time_constant_s: float = tunable(
        0.0, unit="s", min=0.0, max=10.0, param="MPC_DOB_TAU",
        description="low-pass of the external acceleration handed to the position MPC, floor of max(tau, k L) "
                    "(0 = none)")
    observer_delay_factor: float = tunable(
        0.0, unit="", min=0.0, max=100.0, param="MPC_OBS_DLYK",
        description="observers: the hand-over low-pass is at least this many loop delays (MPC_DELAY_MS plus "
                    "the buses) long")

    delay_compensation: int = tunable(0, unit="", min=0, max=1, param="MPC_DELAY_EN",
                                      description="delay compensation: both MPCs start from the state predicted "
                                                  "over the loop delay with the commands sent (1 on)")
    delay_ms: float = tunable(0.0, unit="ms", min=0.0, max=200.0, param="MPC_DELAY_MS",
                              description="loop delay compensated (sensor + actuator bus), rounded to ticks")

    morph_preview: int = tunable(0, unit="", min=0, max=1, param="MPC_MORPH_EN",
                                 description="morphing preview: the attitude MPC predicts the torque the motor "
                                             "lag leaves out of a formation change's thrust redistribution (1 on)")
    morph_preview_gain: float = tunable(1.0, unit="", min=0.0, max=2.0, param="MPC_MORPH_K",
                                        description="scale of the previewed lag torque (1 = the model)")
    morph_servo_delay_ms: float = tunable(
        0.0, unit="ms", min=0.0, max=500.0, param="MPC_MORPH_DLY",
        description="with the morphing preview: the servos start a commanded change this long after the "
                    "command, so the attitude MPC meets its lag torque ahead (0 = at once)")
    morph_schedule_lead_ms: float = tunable(
        0.0, unit="ms", min=0.0, max=400.0, param="MPC_MORPH_LEAD",
        description="LPV model: schedule the inertia on the previewed arms this far ahead (0 = measured)")

    attitude_setpoint_ramp_s: float = tunable(
        0.0, unit="s", min=0.0, max=1.0, param="MPC_ATT_RAMP",
        description="the roll/pitch/yaw setpoint goes from the last to the new one linearly over this time "
                    "(0 = a step at each position-MPC tick, as the paper)")
    rate_filter_noise_rad_s2: float = tunable(
        0.0, unit="rad/s^2", min=0.0, max=1000.0, param="MPC_RATE_KF_Q",
        description="body-rate filter for the attitude MPC: unmodelled angular acceleration of its torque "
                    "model (smaller: smoother, slower); 0 = the measured rates as they are")
    rate_filter_gyro_noise_rad_s: float = tunable(
        0.0024, unit="rad/s", min=1e-5, max=1.0, param="MPC_RATE_KF_R",
        description="body-rate filter: the measured rates' noise per tick (the gyro's)")
    rate_filter_bias_noise_rad_s2_sqrt_s: float = tunable(
        0.0, unit="rad/s^2/sqrt(s)", min=0.0, max=1000.0, param="MPC_RATE_KF_QB",
        description="body-rate filter: random walk of the angular-acceleration bias it estimates beside "
                    "the rate (0 = no bias state)")
    rate_filter_gate_rad_s: float = tunable(
        0.1, unit="rad/s", min=0.001, max=10.0, param="MPC_RATE_KF_GATE",
        description="body-rate filter: an innovation beyond this passes the measured rates and restarts it")

    def __post_init__(self) -> None:
        validate(self)


class MpcCascade:
    """Position MPC → attitude MPC, with the switchable parts of :class:`CascadeParts`.

    Parameters
    ----------
    name : str
        Registry name (``paper``, ``default``).
    airframe : Airframe
        The nominal airframe (mass, thrust limit, formations, LPV inertia model).
    tuning : ControllerTuning
    control_rate_hz : int
    initial_formation : str
    parts : CascadeParts
    """

    def __init__(self, name: str, airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int,
                 initial_formation: str, parts: CascadeParts) -> None:
        self.name = name
        self.parts = parts
        self.control_rate_hz = control_rate_hz
        inertias = {f.name: f.inertia_table_kgm2 for f in airframe.formations}
        att_tuning = dataclasses.replace(tuning.attitude, initial_formation=initial_formation)
        geo = GeometryConstants.from_airframe(airframe)   # airframe-only numbers, once

        def lpv_inertia(th: np.ndarray) -> np.ndarray:
            inertia = geometry_snapshot_scalar(th.tolist(), geo)[2]
            return np.array((inertia[0], inertia[4], inertia[8]))

        def principal_inertia(arms: tuple[float, float, float, float]) -> tuple[float, float, float]:
            inertia = geometry_snapshot_scalar(arms, geo)[2]     # the floats lpv_inertia puts in its array
            return inertia[0], inertia[4], inertia[8]

        self._principal_inertia = principal_inertia
        self._inertia_arms: tuple | None = None       # the rate filter's inertia, at these arms
        self._inertia_now = (0.0, 0.0, 0.0)
        self.model_mode = tuning.attitude.model_mode
        self.attitude_mpc = AttitudeMpc(att_tuning, inertias, inertia_fn=lpv_inertia)
        self.position_mpc = PositionMpc(tuning.position, airframe.mass_kg, airframe.max_total_thrust_n)
        self._att_ref = np.zeros(3)
        self._att_ref_from = np.zeros(3)     # the setpoint ramp (MPC_ATT_RAMP): from, to, ticks done, ticks
        self._att_ref_to = np.zeros(3)
        self._ramp_done = 0
        self._ramp_ticks = 0
        self.rate_filter: RateFilter | None = None
        self._thrust_n = 0.0
        self.mass_kg = airframe.mass_kg
        self.max_thrust_n = airframe.max_total_thrust_n
        ts = 1.0 / control_rate_hz
        self._ts = ts
        self._motor_tc = airframe.motor_time_constant_s
        self._pos_tuning = tuning.position
        self.position_observer: AccelerationDisturbanceObserver | None = None
        self.torque_observer: TorqueDisturbanceObserver | None = None
        self._was_armed = False
        self._arm_height_m: float | None = None
        self._airborne = False
        self._pos_saturated = False
        self._prev_torque_est = np.zeros(3)
        # the torque observer's anti-windup bound (the attitude MPC's box less 1e-6), per axis as floats,
        # made again only when the MPC's tuning object changes (a new or swapped attitude MPC)
        self._tq_limit_of: object = None
        self._tq_limit: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._morph_lead_ticks = 0
        self._delay_ticks = 0
        self._att_hist: dp.CommandHistory | None = None
        self._pos_hist: dp.CommandHistory | None = None
        self._pos_model = dp.position_model_at(*continuous_position_model(tuning.position, GRAVITY_M_S2), ts)
        self._airframe = airframe
        self.morph_preview: MorphPreview | None = None
        self.set_parts(parts)

    # -- ControlLaw ------------------------------------------------------------------
    @property
    def model(self) -> str:
        return self.attitude_mpc.formation if self.model_mode == "switching" else "LPV"

    @property
    def solver_failures(self) -> tuple[int, int]:
        return int(self.attitude_mpc.failures), int(self.position_mpc.stats["failures"])

    def formation_commanded(self, name: str) -> None:
        if self.model_mode == "switching":
            self.attitude_mpc.select_formation(name)

    def set_parts(self, parts: CascadeParts) -> None:
        """Switch the parts (a PARAM_SET between ticks): a part switched on starts from zero."""
        old = getattr(self, "parts", None)
        self.parts = parts
        if parts.position_observer:
            if self.position_observer is None or old is None or _observer_tuning_changed(old, parts, "position"):
                self.position_observer = AccelerationDisturbanceObserver(
                    self._ts, parts.position_observer_noise_m_s2, parts.position_observer_accel_noise_m_s2,
                    parts.position_observer_position_noise_m, parts.position_observer_velocity_noise_m_s,
                    parts.position_observer_limit_m_s2, self._motor_tc, self._pos_tuning.drag_coefficient_1_s,
                    GRAVITY_M_S2)
            self.position_observer.set_handover_time_constant(handover_time_constant_s(
                parts.position_observer_time_constant_s, parts.observer_delay_factor, parts.delay_ms * 1e-3))
        else:
            self.position_observer = None
        if parts.torque_observer:
            if self.torque_observer is None or old is None or _observer_tuning_changed(old, parts, "torque"):
                self.torque_observer = TorqueDisturbanceObserver(
                    self._ts, parts.torque_observer_noise_nm, parts.torque_observer_rate_noise_rad_s,
                    parts.torque_observer_alpha_noise_rad_s2, parts.torque_observer_limit_nm)
            self.torque_observer.set_handover_time_constant(handover_time_constant_s(
                parts.torque_observer_time_constant_s, parts.observer_delay_factor, parts.delay_ms * 1e-3))
        else:
            self.torque_observer = None
        if parts.morph_preview:
            if self.morph_preview is None:
                self.morph_preview = MorphPreview(self._airframe, self.control_rate_hz,
                                                  self.attitude_mpc.tuning.prediction_horizon_steps)
                self.attitude_mpc.prepare_input_offsets()
        else:
            self.morph_preview = None
        self._morph_lead_ticks = int(round(parts.morph_schedule_lead_ms * 1e-3 * self.control_rate_hz))
        self._ramp_ticks = int(round(parts.attitude_setpoint_ramp_s * self.control_rate_hz))
        if parts.rate_filter_noise_rad_s2 > 0.0:
            if self.rate_filter is None or old is None or \
                    old.rate_filter_noise_rad_s2 != parts.rate_filter_noise_rad_s2 or \
                    old.rate_filter_gyro_noise_rad_s != parts.rate_filter_gyro_noise_rad_s or \
                    old.rate_filter_gate_rad_s != parts.rate_filter_gate_rad_s or \
                    old.rate_filter_bias_noise_rad_s2_sqrt_s != parts.rate_filter_bias_noise_rad_s2_sqrt_s:
                self.rate_filter = RateFilter(self._ts, parts.rate_filter_noise_rad_s2,
                                              parts.rate_filter_gyro_noise_rad_s, parts.rate_filter_gate_rad_s,
                                              parts.rate_filter_bias_noise_rad_s2_sqrt_s)
        else:
            self.rate_filter = None
        ticks = dp.delay_ticks(parts.delay_ms, self.control_rate_hz) if parts.delay_compensation else 0
        if ticks != self._delay_ticks or (ticks and self._att_hist is None):
            self._delay_ticks = ticks
            self._att_hist = dp.CommandHistory(ticks, 6) if ticks else None
            self._pos_hist = dp.CommandHistory(ticks, 4, np.append(self.position_mpc.applied_input, 0.0)) \
                if ticks else None

    @property
    def formation_lead_s(self) -> float:
        """How long after a formation command its servo ramp starts, s (the morphing preview's
        ``MPC_MORPH_DLY``; 0 without the preview, as the paper)."""
        return self.parts.morph_servo_delay_ms * 1e-3 if self.parts.morph_preview else 0.0

    @property
    def delay_ticks(self) -> int:
        """The loop delay compensated, control ticks (0: off)."""
        return self._delay_ticks

    def reset(self) -> None:
        """Forget the disturbance estimates (arming): they learn again once airborne."""
        self._reset_observers()
        if self._att_hist is not None and self._pos_hist is not None:
            self._att_hist.clear()
            self._pos_hist.clear(np.append(self.position_mpc.applied_input, 0.0))
        self._arm_height_m = None
        self._airborne = False

    def flight_mode_changed(self) -> None:
        """The flight logic changed its mode: with ``MPC_DOB_RST`` 1 the disturbance estimates
        restart from zero (and learn again at once, the vehicle being airborne); with 0 (the
        default) they describe the vehicle, not the mode, and are kept (docs/control.md)."""
        if self.parts.observer_mode_reset:
            self._reset_observers()

    def prepare_next_tick(self) -> None:
        """What the next :meth:`step` would compute first from this tick's state alone, made now:
        the delay compensation's command histories (:meth:`CommandHistory.prepare`) and the
        position observer's predict step (:meth:`AccelerationDisturbanceObserver.prepare`).
        The controller process calls it after its reply has left, while the SITL steps; each is
        dropped if its inputs change before the next step uses it, so the next step's answer
        is the same to the bit whether or when this ran."""
        if self._att_hist is not None:
            self._att_hist.prepare()
        if self._pos_hist is not None:
            self._pos_hist.prepare()
        if self.position_observer is not None:
            self.position_observer.prepare()

    def _inertia_at(self, arm_angles_rad: np.ndarray, otherwise: tuple) -> tuple:
        """Principal inertias (kg·m²) of the nominal airframe at these arm angles, recomputed only when
        they move (~7 µs); ``otherwise`` for arms that are not 4 finite angles."""
        if isinstance(arm_angles_rad, np.ndarray) and arm_angles_rad.ndim == 1:
            arms = tuple(arm_angles_rad.tolist())      # the same floats, ~1 us less than float() of each
        else:
            arms = tuple(float(a) for a in arm_angles_rad)
        if len(arms) != 4 or not math.isfinite(sum(arms)):
            return otherwise
        if arms != self._inertia_arms:
            self._inertia_arms = arms
            self._inertia_now = self._principal_inertia(arms)
        return self._inertia_now

    def _reset_observers(self) -> None:
        for obs in (self.position_observer, self.torque_observer, self.rate_filter):
            if obs is not None:
                obs.reset()

    @property
    def disturbance_m_s2(self) -> np.ndarray:
        """The position observer's external acceleration, NED, m/s² (zeros when off)."""
        return np.zeros(3) if self.position_observer is None else self.position_observer.estimate_m_s2

    @property
    def disturbance_torque_nm(self) -> np.ndarray:
        """The torque observer's external torque, FRD, N·m (zeros when off)."""
        return np.zeros(3) if self.torque_observer is None else self.torque_observer.d_nm.copy()

    def _track_airborne(self, inp: ControlInput) -> None:
        if inp.armed and not self._was_armed:
            self.reset()
        self._was_armed = inp.armed
        if not inp.armed:
            self._airborne = False
            self._arm_height_m = None
            return
        z = float(inp.estimate.position_ned_m[2])
        if self._arm_height_m is None and math.isfinite(z):
            self._arm_height_m = z
        if not self._airborne and self._arm_height_m is not None and self._arm_height_m - z >= \
                self.parts.airborne_height_m:
            self._airborne = True

    def step(self, inp: ControlInput) -> ControlOutput:
        pos_us = math.nan
        pos_fallback = False
        eul = inp.euler_rad
        est = inp.estimate
        pos_obs, tq_obs, rate_flt = self.position_observer, self.torque_observer, self.rate_filter
        if pos_obs is not None or tq_obs is not None or rate_flt is not None:
            self._track_airborne(inp)
        att_hist, pos_hist = self._att_hist, self._pos_hist
        att_sent = None if att_hist is None else att_hist.rows()      # oldest first: [tau_before, u]
        pos_sent = None if pos_hist is None else pos_hist.rows()      # [phi_cmd, theta_cmd, a_T, T]
        d_acc = None
        if pos_obs is not None:
            d_acc = pos_obs.update(est.position_ned_m, est.velocity_ned_m_s,
                                   learn=self._airborne and not self._pos_saturated)
        if inp.new_reference and inp.reference is not None:
            win = inp.reference
            state8 = np.concatenate([est.position_ned_m, est.velocity_ned_m_s, eul[:2]])
            if pos_hist is not None:    # delay compensation: start from the state predicted over the delay
                a, b, c, g = self._pos_model
                dc = None if d_acc is None else dp.disturbance_term(g, d_acc, float(eul[2]))
                state8 = dp.predict_position(a, b, c, state8, float(eul[2]), pos_sent[:, :3], dc)
            out = self.position_mpc.step(state8, win.positions_ned_m, win.velocities_ned_m_s,
                                         yaw_rad=eul[2], yaw_reference_rad=0.0, disturbance_ned_m_s2=d_acc)
            new_ref = np.array([out.roll_rad, out.pitch_rad, out.yaw_rad])
            if self._ramp_ticks > 1:
                # MPC_ATT_RAMP: from where the setpoint is now to the new one, linearly
                self._att_ref_from = self._att_ref.copy()
                new_ref[2] = self._att_ref[2] + (new_ref[2] - self._att_ref[2] + math.pi) % (2.0 * math.pi) - math.pi
                self._att_ref_to = new_ref
                self._ramp_done = 0
            else:
                self._att_ref = new_ref
            self._thrust_n = float(out.thrust_n)
            pos_us = out.solve_time_s * 1e6
            pos_fallback = out.fallback
            if pos_obs is not None:
                # anti-windup: the tilt at its box or the thrust at a bound cannot answer d
                lim = self._pos_tuning.roll_pitch_command_limit_rad - 1e-6
                self._pos_saturated = (abs(out.roll_rad) >= lim or abs(out.pitch_rad) >= lim
                                       or out.thrust_n <= 1e-6 or out.thrust_n >= self.max_thrust_n - 1e-6)
        if self._ramp_ticks > 1 and self._ramp_done < self._ramp_ticks:
            self._ramp_done += 1
            frac = self._ramp_done / self._ramp_ticks
            # per axis in floats: the same operations as from + frac * (to - from) on the arrays
            r0, r1 = self._att_ref_from.tolist(), self._att_ref_to.tolist()
            self._att_ref = np.array([r0[0] + frac * (r1[0] - r0[0]), r0[1] + frac * (r1[1] - r0[1]),
                                      r0[2] + frac * (r1[2] - r0[2])])
        d_tq = None
        att_rates = inp.euler_rates_rad_s
        if tq_obs is not None or rate_flt is not None:
            mpc = self.attitude_mpc
            # the torque in the plant when the measurement was taken: with delay compensation
            # the estimate of D ticks ago (the rates are that old), else this tick's
            tq_now = mpc.torque_estimate_nm if att_sent is None else att_sent[0, :3].copy()
            applied = 0.5 * (self._prev_torque_est + tq_now)   # mean torque over the last tick
            inertia = tuple(mpc.active_qp.inertia_kgm2.tolist())
            if tq_obs is not None:
                if mpc.tuning is not self._tq_limit_of:
                    self._tq_limit_of = mpc.tuning
                    self._tq_limit = tuple(np.broadcast_to(
                        np.asarray(mpc.tuning.torque_limit_nm, dtype=float) - 1e-6, (3,)).tolist())
                saturated = torque_at_bound(tq_now.tolist(), self._tq_limit)
                d_tq = tq_obs.update(inp.euler_rates_rad_s, applied, inertia,
                                     learn=self._airborne and not saturated)
            if rate_flt is not None:
                # MPC_RATE_KF_Q: the rates through the MPC's own model: its torque plus the external torque
                # it is handed (the observer's raw estimate follows the gyro's noise within two ticks)
                # and the inertia of the airframe at the measured arms: a switched model's is the new
                # formation's from the command on (X -> H: Iyy 0.0044 -> 0.0018 at once, the arms 3 s
                # later), which made the filter's rate 2.4x too fast and the pitch oscillate +-6 deg
                moved_by = applied if d_tq is None else applied + d_tq
                att_rates = rate_flt.update(att_rates, moved_by, self._inertia_at(inp.arm_angles_rad, inertia),
                                            in_flight=self._airborne)
            self._prev_torque_est = tq_now     # tau_k: the start of the next interval
        if att_sent is not None:
            mpc = self.attitude_mpc
            qp = mpc.active_qp
            # predict_attitude reads the angles into a new state vector: no copy of them needed here
            att_eul, att_rates = dp.predict_attitude(qp.a, qp.b, eul, att_rates, att_sent[0, :3],
                                                     att_sent[:, 3:], d_tq)
            tau_before = mpc.torque_estimate_nm
        else:
            att_eul = np.array(eul)
        offsets, arms, preview_us = None, inp.arm_angles_rad, 0.0
        preview = self.morph_preview
        if preview is not None:
            t0 = time.perf_counter()
            # with delay compensation the measured arms are D ticks older than the command's start
            k = preview.update(inp.time_s, inp.arm_trajectory, inp.arm_angles_rad, inp.servo_targets_rad,
                               measured_age_steps=self._delay_ticks)
            if k is not None:
                offsets = preview.offsets(k, self._thrust_n if inp.armed else 0.0,
                                          self.attitude_mpc.torque_estimate_nm, self.parts.morph_preview_gain)
                lead = self._morph_lead_ticks
                if lead:
                    arms = preview.arms_at(k, lead)
            preview_us = (time.perf_counter() - t0) * 1e6
        att = self.attitude_mpc.step(att_eul, att_rates, self._att_ref, arms,
                                     torque_disturbance_nm=d_tq, input_offsets_nm=offsets)
        if att_hist is not None and pos_hist is not None:
            # the input acting on the torque: the demand plus the preview's offset (the estimate's model)
            applied = att.torque_nm if offsets is None else att.torque_nm + offsets[0]
            # rows as lists of floats (the buffer's row takes the same values; np.concatenate and np.append
            # with the row store cost 2.5 us, the lists 1.0)
            att_hist.push(tau_before.tolist() + applied.tolist())
            pos_hist.push(self.position_mpc.applied_input.tolist() + [self._thrust_n if inp.armed else 0.0])
        if pos_obs is not None:
            # the thrust acting until the next estimate's time: with delay compensation the one sent
            # D ticks ago (the estimates are D ticks old), else this tick's
            thrust = (self._thrust_n if inp.armed else 0.0) if pos_sent is None else float(pos_sent[0, 3])
            pos_obs.command(thrust, self.mass_kg, est.quaternion_wxyz, est.velocity_ned_m_s)
        return ControlOutput(self._thrust_n, att.torque_nm, self._att_ref, self.model,
                             att.solve_time_s * 1e6 + preview_us, pos_us, att.fallback, pos_fallback)

    def attitude_step(self, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
                      reference_euler_rad: np.ndarray, arm_angles_rad: np.ndarray) -> ControlOutput:
        att = self.attitude_mpc.step(euler_rad, euler_rates_rad_s, reference_euler_rad, arm_angles_rad)
        return ControlOutput(0.0, att.torque_nm, np.asarray(reference_euler_rad, dtype=float), self.model,
                             att.solve_time_s * 1e6, math.nan, att.fallback, False)


def torque_at_bound(torque_nm: Sequence[float], bound_nm: tuple[float, float, float]) -> bool:
    """Whether any axis has ``|torque_nm[i]| >= bound_nm[i]`` (N·m; NaN is not at its bound, as numpy's
    comparison): the torque observer's anti-windup test, three Python comparisons instead of
    ``np.any(np.abs(tau) >= bound)`` (3.7 µs alone, ~6 µs a tick in the flight, for a 3-vector)."""
    t0, t1, t2 = torque_nm
    return abs(t0) >= bound_nm[0] or abs(t1) >= bound_nm[1] or abs(t2) >= bound_nm[2]


def _observer_tuning_changed(old: CascadeParts, new: CascadeParts, which: str) -> bool:
    """A filter parameter changed (the hand-over low-pass is set in place, keeping the estimate)."""
    return any(getattr(old, f) != getattr(new, f) for f in CascadeParts.__dataclass_fields__
               if f.startswith(which + "_observer_") and not f.endswith("_time_constant_s"))


__all__ = ["CascadeParts", "MpcCascade", "torque_at_bound"]
