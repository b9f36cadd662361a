"""Delay compensation: the state the MPCs start from, predicted over the loop's delay.

A Smith-predictor-like step before each QP (issue 16 item 3). With a loop delay of
``D`` control ticks (sensor bus + actuator bus, ``D = round(delay / T)``), the estimate of
tick ``k`` is the state at ``t_k - T_s`` and the command sent at ``t_k`` acts from
``t_k + T_a`` (``T_s + T_a = D T``). The command being computed therefore acts on the state
at ``t_k + T_a``, which is the measured state moved on by the commands already sent in the
last ``D`` ticks (they act over ``[t_k - T_s, t_k + T_a)``, oldest first)::

    x_pred = A^D x_meas + sum_{j=0}^{D-1} A^{D-1-j} (B u_{k-D+j} + c)

with each MPC's own discrete model at the control tick ``T`` (zero-order hold):

* attitude, ``x = [eta, eta_dot, tau]`` (9): the attitude MPC's ``A, B`` of the active
  model; the torque state at ``t_k - T_s`` is the MPC's own torque estimate of ``D`` ticks
  ago, the inputs the torques sent since (with a torque-observer estimate ``d`` the
  shifted coordinates ``tau + d``, ``u + d`` of :class:`~firmware_model.control.attitude_mpc.AttitudeMpc`);
* position, ``x = [p, v, phi, theta]`` (8) in the heading frame: the position MPC's
  continuous model (drag, tilt lag, gravity ``c``, and an external acceleration estimate
  when the observer is on) discretised at ``T``; the inputs are the position MPC's commands
  ``[phi_cmd, theta_cmd, a_T]`` in force at each of those ticks.

``D = 0`` is the identity (nothing is predicted). Everything here is pure except
:class:`CommandHistory`, a fixed-size ring buffer of what was sent.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.control.matrix_functions import expm


def delay_ticks(delay_ms: float, control_rate_hz: float) -> int:
    """The loop delay in whole control ticks, ``round(delay / T)``.

    Raises
    ------
    ValueError
        For a negative or non-finite delay, or a rate <= 0 (naming the value).
    """
    if not (isinstance(delay_ms, (int, float)) and math.isfinite(delay_ms) and delay_ms >= 0.0):
        raise ValueError(f"delay_ms: {delay_ms!r} must be a finite number >= 0")
    if not (math.isfinite(control_rate_hz) and control_rate_hz > 0.0):
        raise ValueError(f"control_rate_hz: {control_rate_hz!r} must be > 0")
    return int(round(delay_ms * 1e-3 * control_rate_hz))


def discretise_affine(ac: np.ndarray, bc: np.ndarray, cc: np.ndarray, dt_s: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of ``dx/dt = Ac x + Bc u + c`` over ``dt_s`` (input and c held).

    Returns ``(A, B, c_d)`` with ``x+ = A x + B u + c_d``.
    """
    n, m = bc.shape
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = ac
    aug[:n, n:n + m] = bc
    aug[:n, n + m] = cc
    e = expm(aug * dt_s)
    return e[:n, :n].copy(), e[:n, n:n + m].copy(), e[:n, n + m].copy()


def predict_linear(a: np.ndarray, b: np.ndarray, x0: np.ndarray, inputs: np.ndarray,
                   c: np.ndarray | None = None) -> np.ndarray:
    """``x_{j+1} = A x_j + B u_j (+ c)`` over the rows of ``inputs`` (oldest first); returns the last x.

    ``inputs`` of shape (0, m) returns ``x0`` unchanged (a copy).
    """
    x = np.array(x0, dtype=float)
    for u in np.asarray(inputs, dtype=float):
        x = a @ x + b @ u
        if c is not None:
            x = x + c
    return x


def predict_attitude(a: np.ndarray, b: np.ndarray, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
                     torque_then_nm: np.ndarray, torques_sent_nm: np.ndarray,
                     torque_disturbance_nm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Euler angles and rates predicted over the delay with the attitude MPC's model.

    Parameters
    ----------
    a, b : ndarray, shapes (9, 9), (9, 3)
        The attitude MPC's discrete model at the control tick.
    euler_rad, euler_rates_rad_s : ndarray, shape (3,)
        Measured (as old as the delay), rad, rad/s.
    torque_then_nm : ndarray, shape (3,)
        The MPC's torque-state estimate at the measurement's time (``D`` ticks ago), N·m.
    torques_sent_nm : ndarray, shape (D, 3)
        Torques sent in the last ``D`` ticks, oldest first, N·m.
    torque_disturbance_nm : ndarray, shape (3,), optional
        External torque ``d`` (the torque observer): predicted in ``tau + d``, ``u + d``.

    Returns
    -------
    (euler_rad, euler_rates_rad_s) predicted, each shape (3,).
    """
    x0 = np.concatenate([euler_rad, euler_rates_rad_s, torque_then_nm]).astype(float)
    u = np.asarray(torques_sent_nm, dtype=float).reshape(-1, 3)
    if torque_disturbance_nm is not None:
        x0[6:9] += torque_disturbance_nm
        u = u + np.asarray(torque_disturbance_nm, dtype=float)
    x = predict_linear(a, b, x0, u)
    return x[0:3], x[3:6]


def _rotate_horizontal(state8: np.ndarray, yaw_rad: float) -> np.ndarray:
    """NED -> heading frame of ``yaw_rad`` (positions and velocities; angles unchanged)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    x = np.array(state8, dtype=float)
    x[0], x[1] = c * state8[0] + s * state8[1], -s * state8[0] + c * state8[1]
    x[3], x[4] = c * state8[3] + s * state8[4], -s * state8[3] + c * state8[4]
    return x


def predict_position(a: np.ndarray, b: np.ndarray, c: np.ndarray, state8: np.ndarray, yaw_rad: float,
                     commands_sent: np.ndarray, disturbance_c: np.ndarray | None = None) -> np.ndarray:
    """``[p, v, phi, theta]`` (NED) predicted over the delay with the position MPC's model.

    Parameters
    ----------
    a, b, c : ndarray, shapes (8, 8), (8, 3), (8,)
        The position model discretised at the control tick (:func:`position_model_at`).
    state8 : ndarray, shape (8,)
        Measured ``[p_NED (m), v_NED (m/s), roll, pitch (rad)]``.
    yaw_rad : float
        The heading frame the model holds in (yaw constant over the delay), rad.
    commands_sent : ndarray, shape (D, 3)
        ``[phi_cmd (rad), theta_cmd (rad), a_T (m/s^2)]`` in force at each of the last D
        ticks, oldest first.
    disturbance_c : ndarray, shape (8,), optional
        The per-tick affine term of an external acceleration (:func:`disturbance_term`),
        added to ``c``.
    """
    x = _rotate_horizontal(np.asarray(state8, dtype=float), yaw_rad)
    cc = c if disturbance_c is None else c + disturbance_c
    x = predict_linear(a, b, x, np.asarray(commands_sent, dtype=float).reshape(-1, 3), cc)
    return _rotate_horizontal(x, -yaw_rad)


def position_model_at(ac: np.ndarray, bc: np.ndarray, cc: np.ndarray, dt_s: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The position model at the control tick, plus ``G`` (8, 3): the per-tick effect of a held
    external acceleration on ``(p, v)`` (heading frame), so ``c_d(d) = G d``."""
    a, b, c = discretise_affine(ac, bc, cc, dt_s)
    n = ac.shape[0]
    bd = np.zeros((n, 3))
    bd[3:6, :] = np.eye(3)
    _, g, _ = discretise_affine(ac, bd, np.zeros(n), dt_s)
    return a, b, c, g


def disturbance_term(g: np.ndarray, disturbance_ned_m_s2: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``G d_h``: a NED external acceleration rotated into the heading frame, per tick."""
    d = np.asarray(disturbance_ned_m_s2, dtype=float)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    dh = np.array([cy * d[0] + sy * d[1], -sy * d[0] + cy * d[1], d[2]])
    return g @ dh


class CommandHistory:
    """Ring buffer of the last ``depth`` rows sent (one row per control tick).

    Starts filled with ``initial`` (what was in force before anything was sent).
    """

    def __init__(self, depth: int, width: int, initial: np.ndarray | None = None) -> None:
        if depth < 0 or width <= 0:
            raise ValueError(f"CommandHistory: depth {depth!r} must be >= 0 and width {width!r} > 0")
        self.depth = int(depth)
        self.width = int(width)
        self._buf = np.zeros((max(self.depth, 1), self.width))
        self._next = 0
        self._prepared: np.ndarray | None = None   # rows() computed ahead by prepare()
        self.clear(initial)

    def clear(self, initial: np.ndarray | None = None) -> None:
        self._buf[:] = 0.0 if initial is None else np.asarray(initial, dtype=float)
        self._next = 0
        self._prepared = None

    def push(self, row: np.ndarray) -> None:
        if self.depth == 0:
            return
        self._buf[self._next] = row
        self._next = (self._next + 1) % self.depth
        self._prepared = None

    def prepare(self) -> None:
        """Compute the next :meth:`rows` now: the controller process calls it after its reply
        has left, while the SITL steps, so that the next tick finds the array ready (~10 µs of
        ``np.roll`` off the lockstep's path). A push or clear before that :meth:`rows` drops it,
        so :meth:`rows` always answers the buffer as it is."""
        if self.depth and self._prepared is None:
            self._prepared = np.roll(self._buf, -self._next, axis=0)

    def rows(self) -> np.ndarray:
        """The last ``depth`` rows, oldest first, shape (depth, width) (a copy)."""
        if self.depth == 0:
            return np.zeros((0, self.width))
        out = self._prepared
        if out is not None:
            self._prepared = None   # handed out once: the caller owns it, as a fresh copy
            return out
        return np.roll(self._buf, -self._next, axis=0)


__all__ = ["CommandHistory", "delay_ticks", "discretise_affine", "disturbance_term", "position_model_at",
           "predict_attitude", "predict_linear", "predict_position"]
