"""Position (trajectory-tracking) MPC: the outer loop of the paper's control scheme.

Linear model of Kamel et al. 2017 (ETH ``mav_control_rw`` linear MPC), written in the
project frames (world NED, body FRD). States and inputs::

    x = [p_N, p_E, p_D, v_N, v_E, v_D, phi, theta]       (m, m, m, m/s, m/s, m/s, rad, rad)
    u = [phi_cmd, theta_cmd, a_T]                          (rad, rad, m/s^2)

``a_T = T / m`` is the collective thrust per unit mass. The QP works in m/s^2 on that
channel exactly as ``mav_control_rw`` does, so the weights (8 on ``a_T``, 0.0025 on its
rate) keep one meaning whatever the mass; the output is converted to newtons. For the
paper's 1 kg vehicle the two units coincide numerically.

Derivation of the signs (NED/FRD, ZYX Euler angles, ``R = Rz(psi) Ry(theta) Rx(phi)``).
The thrust ``T`` acts along body ``-z``; in the world frame it is ``-T R e3`` with::

    R e3 = [c(psi) s(theta) c(phi) + s(psi) s(phi),
            s(psi) s(theta) c(phi) - c(psi) s(phi),
            c(theta) c(phi)]

Gravity is ``+g`` along world ``z`` (down). With ``psi = 0`` and small angles
(``T/m ~ g`` in the horizontal terms)::

    dv_N/dt = -k_D v_N - g theta        (nose down, theta < 0, accelerates north)
    dv_E/dt = -k_D v_E + g phi          (right wing down, phi > 0, accelerates east)
    dv_D/dt =  g - a_T                  (more thrust accelerates up, i.e. towards -D)
    dphi/dt   = (K_phi   phi_cmd   - phi)   / tau_phi
    dtheta/dt = (K_theta theta_cmd - theta) / tau_theta

``mav_control_rw`` writes ``+g theta`` and ``-g phi`` because it is ENU/FLU; both signs
flip in NED/FRD. No drag is modelled on the vertical axis (as the issue specifies).

Non-zero yaw: the problem is solved in the *heading frame* (world rotated by the measured
yaw about the down axis). In that frame the thrust direction is exactly the ``psi = 0``
expression above with the body's own roll and pitch, so the QP's roll/pitch are the body
commands and the 12 deg box limits the real body angles. The state weights and drag are
identical on the two horizontal axes, so the rotation does not change the cost (if x and
y weights are configured differently, they apply along the heading axes). The
approximation is that yaw stays constant over the 2 s horizon (the paper holds
``psi* = 0``).

Cost (condensed QP in ``U = [u_0 .. u_{N-1}]``)::

    J = sum_{k=1}^{N-1} |x_k - r_k|_Q^2 + |x_N - r_N|_P^2
      + sum_{k=0}^{N-1} |u_k - u_ss,k|_R^2 + sum_{k=0}^{N-1} |u_k - u_{k-1}|_W^2

where ``u_{-1}`` is the input applied last call. The input is penalised as its deviation
from the steady-state input ``u_ss`` (hover thrust ``g`` plus the tilt and thrust that the
reference velocity and acceleration need against drag), as ``mav_control_rw`` does: with
a constant reference and a matching model the optimum is then ``u = u_ss`` exactly at the
reference, so there is no steady-state offset (a plain ``|u|_R^2`` would pull the thrust
below hover and leave the vehicle sagging). Model *mismatch* (mass, thrust scale) still
gives an offset: ``mav_control_rw`` removes it with a disturbance observer, which is not
implemented here.

``W`` is ``diag(input_rate_values)`` by default (the paper's [0.3, 0.3, 0.0025] read as
``mav_control_rw``'s rate-penalty weights, see NOTES.md); with
``rate_limits_as_hard_constraints`` the same numbers are hard limits ``|du_k| <= value``
per step of ``sample_time_s`` (rad, rad, m/s^2) and ``W = 0``. ``P`` is the solution of
the discrete algebraic Riccati equation of ``(A, B, Q, R)`` (``terminal_cost: riccati``,
as ``mav_control_rw``) or ``Q`` (``terminal_cost: stage``).

Bounds: ``|phi_cmd|, |theta_cmd| <= roll_pitch_command_limit`` (hard, 12 deg) and
``0 <= a_T <= max_thrust_n / m`` on the vertical thrust per mass. The output collective
thrust is ``m a_T / (cos(phi) cos(theta))`` of the *measured* angles when
``tilt_compensation`` is on (as ``mav_control_rw``), then clipped to ``[0, max_thrust_n]``.

Call rate: the rate penalty/limit is per prediction step, and the first move is measured
against the input returned by the previous call, so call :meth:`PositionMpc.step` once
per ``sample_time_s`` (10 Hz, as the paper). Calling it faster (``mav_control_rw`` re-solves
at 100 Hz on a 0.1 s model) works, but then a hard rate limit applies per call.

The QP is built once (Hessian, constraint matrix and a single precomputed gradient map)
and solved with DAQP (dense active set, exact, warm-started); only the gradient and the
bounds change online. The solver is set up once; a non-optimal status or a non-finite
result gives a defined fallback (the previous plan shifted by one step per failed call,
and once that is used up, hover thrust with a level attitude). Each one is counted, no
exception is raised in ``step`` and no NaN is returned.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from firmware_model.control.matrix_functions import expm, solve_discrete_are   # build time only (numpy; no scipy in the process)

from firmware_model.control.qp_backends import DaqpBackend, QpBackend, QpResult

from foldquad_core.config import CONFIGS_DIR, ConfigError, Section, load_yaml
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.tunables import Param, read_section, tunable, validate
from foldquad_core.finite import all_finite

#: Default tuning file.
DEFAULT_TUNING_PATH = CONFIGS_DIR / "tuning" / "position_mpc.yaml"

#: Number of model states and inputs.
N_STATES = 8
N_INPUTS = 3

#: DAQP's accepted constraint violation for this QP (m/s^2 and rad rows): DAQP's default is
#: 1e-6; the rate rows are not clipped afterwards, so 1e-9 (the active set is exact; this only
#: tightens the feasibility test).
PRIMAL_TOLERANCE = 1e-9

#: Floor of cos(roll) cos(pitch) used by the tilt compensation (60 deg total tilt); it only
#: matters for angles far outside the 12 deg command box, where it stops thrust blow-up.
_MIN_TILT_COSINE = 0.5


# ---------------------------------------------------------------------------------------
# Tuning
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionMpcTuning:
    """Validated position-MPC parameters (see ``configs/tuning/position_mpc.yaml``).

    Attributes
    ----------
    sample_time_s : float
        Prediction step, s (paper 0.1 s).
    horizon_steps : int
        Prediction horizon N (default 20).
    state_weights : tuple of 8 float
        Diagonal of Q on [p (m), v (m/s), roll, pitch (rad)].
    input_weights : tuple of 3 float
        Diagonal of R on [roll_cmd (rad), pitch_cmd (rad), thrust/mass (m/s^2)].
    input_rate_values : tuple of 3 float
        Rate-penalty weights on du (default) or hard per-step limits (rad, rad, m/s^2).
    rate_limits_as_hard_constraints : bool
        Interpret ``input_rate_values`` as hard limits instead of weights.
    roll_pitch_command_limit_rad : float
        Hard bound on |roll_cmd| and |pitch_cmd|, rad.
    roll_time_constant_s, pitch_time_constant_s : float
        First-order attitude time constants, s.
    roll_gain, pitch_gain : float
        First-order attitude DC gains (dimensionless).
    drag_coefficient_1_s : float
        Horizontal linear drag k_D, 1/s.
    terminal_cost : str
        ``"riccati"`` or ``"stage"``.
    tilt_compensation : bool
        Divide the collective thrust by cos(roll) cos(pitch) of the measured attitude.
    max_solver_iterations : int
        DAQP iteration limit.
    """

    sample_time_s: float = tunable(0.1, unit="s", min=0.0, min_exclusive=True, max=1.0,
                                   description="position MPC prediction step")
    horizon_steps: int = tunable(20, unit="", min=1, max=200, description="position MPC horizon N")
    state_weights: tuple[float, ...] = tunable(
        (40.0, 40.0, 60.0, 80.0, 80.0, 80.0, 0.1, 0.1), length=N_STATES, min=0.0, max=1e5,
        unit="1/m^2, s^2/m^2, 1/rad^2", description="position MPC diagonal of Q",
        param=(Param("MPC_POS_Q_X", (0,), "1/m^2", "position MPC weight Q on north position"),
               Param("MPC_POS_Q_Y", (1,), "1/m^2", "position MPC weight Q on east position"),
               Param("MPC_POS_Q_Z", (2,), "1/m^2", "position MPC weight Q on down position"),
               Param("MPC_POS_Q_VX", (3,), "s^2/m^2", "position MPC weight Q on north velocity"),
               Param("MPC_POS_Q_VY", (4,), "s^2/m^2", "position MPC weight Q on east velocity"),
               Param("MPC_POS_Q_VZ", (5,), "s^2/m^2", "position MPC weight Q on down velocity"),
               Param("MPC_POS_Q_ATT", (6, 7), "1/rad^2", "position MPC weight Q on roll and pitch")))
    input_weights: tuple[float, ...] = tunable(
        (25.0, 25.0, 8.0), length=N_INPUTS, min=1e-3, max=1e5, unit="1/rad^2, s^4/m^2",
        description="position MPC diagonal of R",
        param=(Param("MPC_POS_R_ROLL", (0,), "1/rad^2", "position MPC weight R on the roll command"),
               Param("MPC_POS_R_PITCH", (1,), "1/rad^2", "position MPC weight R on the pitch command"),
               Param("MPC_POS_R_THR", (2,), "s^4/m^2", "position MPC weight R on thrust per mass")))
    input_rate_values: tuple[float, ...] = tunable(
        (0.3, 0.3, 0.0025), length=N_INPUTS, min=0.0, max=1e5, unit="1/rad^2, s^4/m^2 (or rad, m/s^2)",
        description="position MPC input change weights (or hard per-step limits)",
        param=(Param("MPC_POS_DR_RP", (0, 1), "1/rad^2",
                     "position MPC roll/pitch command change weight (or limit)"),
               Param("MPC_POS_DR_THR", (2,), "s^4/m^2", "position MPC thrust change weight (or limit)")))
    rate_limits_as_hard_constraints: bool = tunable(
        False, unit="", description="input_rate_values are hard limits instead of weights")
    roll_pitch_command_limit_rad: float = tunable(
        math.radians(12.0), unit="deg", degrees=True, min=1.0, max=45.0, param="MPC_POS_TILT",
        description="position MPC roll/pitch command limit")
    roll_time_constant_s: float = tunable(0.2, unit="s", min=0.0, min_exclusive=True, max=10.0,
                                          description="first-order roll time constant")
    pitch_time_constant_s: float = tunable(0.2, unit="s", min=0.0, min_exclusive=True, max=10.0,
                                           description="first-order pitch time constant")
    roll_gain: float = tunable(1.0, unit="", min=0.0, min_exclusive=True, max=10.0,
                               description="first-order roll DC gain")
    pitch_gain: float = tunable(1.0, unit="", min=0.0, min_exclusive=True, max=10.0,
                                description="first-order pitch DC gain")
    drag_coefficient_1_s: float = tunable(0.01, unit="1/s", min=0.0, max=10.0,
                                          description="horizontal linear drag k_D")
    terminal_cost: str = tunable("riccati", unit="", choices=("riccati", "stage"),
                                 description="terminal weight: DARE solution or the stage Q")
    tilt_compensation: bool = tunable(True, unit="",
                                      description="divide the thrust by cos(roll) cos(pitch)")
    max_solver_iterations: int = tunable(500, unit="", min=1, max=1_000_000,
                                         description="DAQP active-set iteration limit")

    def __post_init__(self) -> None:
        # Programmatic construction is checked like the YAML path, so a tuning built in a
        # test or a script cannot carry a negative weight into the QP.
        validate(self)
        if self.rate_limits_as_hard_constraints and min(self.input_rate_values) <= 0.0:
            raise ConfigError("<PositionMpcTuning>", "input_rate_values", list(self.input_rate_values),
                              "hard rate limits must all be > 0")


def tuning_from_section(sec: Section) -> PositionMpcTuning:
    """Build a :class:`PositionMpcTuning` from a ``position_mpc`` config section."""
    values = read_section(PositionMpcTuning, sec)
    if values["rate_limits_as_hard_constraints"] and min(values["input_rate_values"]) <= 0.0:
        raise sec.error("input_rate_values", list(values["input_rate_values"]),
                        "hard rate limits must all be > 0")
    return PositionMpcTuning(**values)


def load_position_mpc_tuning(path: str | Path = DEFAULT_TUNING_PATH) -> PositionMpcTuning:
    """Load the ``position_mpc`` section of a tuning YAML file.

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(path)
    root.check_known(("position_mpc", "reference_generator"))
    return tuning_from_section(root.section("position_mpc"))


# ---------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------
def continuous_position_model(tuning: PositionMpcTuning, gravity_m_s2: float = GRAVITY_M_S2
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time model ``dx/dt = Ac x + Bc u + dc`` (signs in the module docstring).

    Returns
    -------
    Ac : ndarray, shape (8, 8)
    Bc : ndarray, shape (8, 3)
        Input columns: roll_cmd (rad), pitch_cmd (rad), thrust/mass (m/s^2).
    dc : ndarray, shape (8,)
        Gravity, m/s^2 on ``v_D``.
    """
    kd = tuning.drag_coefficient_1_s
    ac = np.zeros((N_STATES, N_STATES))
    ac[0:3, 3:6] = np.eye(3)
    ac[3, 3] = -kd
    ac[4, 4] = -kd
    ac[3, 7] = -gravity_m_s2      # pitch
    ac[4, 6] = gravity_m_s2       # roll
    ac[6, 6] = -1.0 / tuning.roll_time_constant_s
    ac[7, 7] = -1.0 / tuning.pitch_time_constant_s
    bc = np.zeros((N_STATES, N_INPUTS))
    bc[6, 0] = tuning.roll_gain / tuning.roll_time_constant_s
    bc[7, 1] = tuning.pitch_gain / tuning.pitch_time_constant_s
    bc[5, 2] = -1.0
    dc = np.zeros(N_STATES)
    dc[5] = gravity_m_s2
    return ac, bc, dc


def discretise_position_model(tuning: PositionMpcTuning, gravity_m_s2: float = GRAVITY_M_S2
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation at ``tuning.sample_time_s``.

    The augmented matrix ``[[Ac, Bc, dc], [0, 0, 0]] * Ts`` is exponentiated, so the
    input and the constant gravity term are both held over the step.

    Returns
    -------
    A : ndarray, shape (8, 8)
    B : ndarray, shape (8, 3)
        Per rad of roll/pitch command and per m/s^2 of thrust/mass.
    d : ndarray, shape (8,)
        Affine gravity term (m, m/s) per step.
    """
    ac, bc, dc = continuous_position_model(tuning, gravity_m_s2)
    n, m = N_STATES, N_INPUTS
    aug = np.zeros((n + m + 1, n + m + 1))
    aug[:n, :n] = ac
    aug[:n, n:n + m] = bc
    aug[:n, n + m] = dc
    e = expm(aug * tuning.sample_time_s)
    return e[:n, :n].copy(), e[:n, n:n + m].copy(), e[:n, n + m].copy()


def steady_state_references(ref_positions_m: np.ndarray, ref_velocities_m_s: np.ndarray,
                            tuning: PositionMpcTuning, gravity_m_s2: float = GRAVITY_M_S2,
                            ) -> tuple[np.ndarray, np.ndarray]:
    """State references and steady-state inputs over the horizon (heading frame).

    The reference acceleration is the forward difference of the velocity samples; the
    steady-state tilt holds it against drag (``theta = -(a_N + k_D v_N)/g``,
    ``phi = (a_E + k_D v_E)/g``) and the thrust per mass is ``g - a_D``. Tilts are clipped
    to the command box so the penalty never pulls towards an infeasible input.

    Parameters
    ----------
    ref_positions_m, ref_velocities_m_s : ndarray, shape (N+1, 3)
        Samples at ``t + k Ts``, k = 0..N.

    Returns
    -------
    state_refs : ndarray, shape (N, 8)
        References of ``x_1 .. x_N``.
    input_refs : ndarray, shape (N, 3)
        Steady-state inputs ``u_ss,0 .. u_ss,N-1``.
    """
    ts = tuning.sample_time_s
    kd = tuning.drag_coefficient_1_s
    lim = tuning.roll_pitch_command_limit_rad
    acc = np.empty_like(ref_velocities_m_s)
    acc[:-1] = np.diff(ref_velocities_m_s, axis=0) / ts
    acc[-1] = acc[-2] if acc.shape[0] > 1 else 0.0
    roll_ss = (acc[:, 1] + kd * ref_velocities_m_s[:, 1]) / gravity_m_s2
    pitch_ss = -(acc[:, 0] + kd * ref_velocities_m_s[:, 0]) / gravity_m_s2
    roll_cmd = np.clip(roll_ss / tuning.roll_gain, -lim, lim)
    pitch_cmd = np.clip(pitch_ss / tuning.pitch_gain, -lim, lim)
    n = ref_positions_m.shape[0] - 1
    state_refs = np.empty((n, N_STATES))
    state_refs[:, 0:3] = ref_positions_m[1:]
    state_refs[:, 3:6] = ref_velocities_m_s[1:]
    state_refs[:, 6] = roll_cmd[1:] * tuning.roll_gain
    state_refs[:, 7] = pitch_cmd[1:] * tuning.pitch_gain
    input_refs = np.empty((n, N_INPUTS))
    input_refs[:, 0] = roll_cmd[:-1]
    input_refs[:, 1] = pitch_cmd[:-1]
    input_refs[:, 2] = gravity_m_s2 - acc[:-1, 2]
    return state_refs, input_refs


# ---------------------------------------------------------------------------------------
# Condensed QP
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CondensedPositionQp:
    """The QP ``min 0.5 U'HU + f'U  s.t.  lo <= U <= hi,  lo_g <= G U <= hi_g``.

    ``f = gradient_map @ [x0 (8), vec(state_refs) (8N), u_prev (3), vec(input_refs) (3N)]
    + gradient_offset``.

    Attributes
    ----------
    hessian : ndarray, shape (3N, 3N)
    gradient_map : ndarray, shape (3N, 8 + 8N + 3 + 3N)
    gradient_offset : ndarray, shape (3N,)
    constraint_matrix : ndarray, shape (mG, 3N)
        Rate rows ``u_k - u_{k-1}`` (``mG = 3N``) with hard rate limits, else ``mG = 0``.
    prediction_state : ndarray, shape (8N, 8)
        ``Sx``: ``X = Sx x0 + Su U + Sd`` with ``X = [x_1 .. x_N]``.
    prediction_input : ndarray, shape (8N, 3N)
    prediction_offset : ndarray, shape (8N,)
    terminal_weight : ndarray, shape (8, 8)
    """

    hessian: np.ndarray
    gradient_map: np.ndarray
    gradient_offset: np.ndarray
    constraint_matrix: np.ndarray
    prediction_state: np.ndarray
    prediction_input: np.ndarray
    prediction_offset: np.ndarray
    terminal_weight: np.ndarray


def build_condensed_qp(tuning: PositionMpcTuning, gravity_m_s2: float = GRAVITY_M_S2
                       ) -> CondensedPositionQp:
    """Condense the horizon into one dense QP (see :class:`CondensedPositionQp`)."""
    a, b, d = discretise_position_model(tuning, gravity_m_s2)
    n, m, hz = N_STATES, N_INPUTS, tuning.horizon_steps
    q = np.diag(tuning.state_weights)
    r = np.diag(tuning.input_weights)
    if tuning.terminal_cost == "riccati":
        # stabilising DARE solution P = Q + A'PA - A'PB (R + B'PB)^-1 B'PA (the model is
        # stabilisable and Q > 0 on every state used, so it exists); symmetrised so the
        # condensed Hessian stays exactly symmetric
        p = solve_discrete_are(a, b, q, r)
        p = 0.5 * (p + p.T)
    else:
        p = q
    sx = np.zeros((n * hz, n))
    su = np.zeros((n * hz, m * hz))
    sd = np.zeros(n * hz)
    powers = [np.eye(n)]
    for k in range(1, hz + 1):
        powers.append(powers[-1] @ a)
    for k in range(hz):                      # row block k holds x_{k+1}
        sx[n * k:n * (k + 1)] = powers[k + 1]
        # Gravity offset: Sd_k = A Sd_{k-1} + d, Sd_0 = d.
        sd[n * k:n * (k + 1)] = (a @ sd[n * (k - 1):n * k] + d) if k else d
        for j in range(k + 1):
            su[n * k:n * (k + 1), m * j:m * (j + 1)] = powers[k - j] @ b
    qbar = np.kron(np.eye(hz), q)
    qbar[n * (hz - 1):, n * (hz - 1):] = p
    rbar = np.kron(np.eye(hz), r)
    # Difference operator: (D U)_k = u_k - u_{k-1}, with u_{-1} supplied separately.
    diff = np.eye(m * hz) - np.eye(m * hz, k=-m)
    e0 = np.zeros((m * hz, m))
    e0[:m] = np.eye(m)
    if tuning.rate_limits_as_hard_constraints:
        wbar = np.zeros((m * hz, m * hz))
        constraint = diff.copy()
    else:
        wbar = np.kron(np.eye(hz), np.diag(tuning.input_rate_values))
        constraint = np.zeros((0, m * hz))
    suq = su.T @ qbar
    hessian = 2.0 * (suq @ su + rbar + diff.T @ wbar @ diff)
    hessian = 0.5 * (hessian + hessian.T)
    gx = 2.0 * suq @ sx
    gr = -2.0 * suq
    gp = -2.0 * diff.T @ wbar @ e0
    gs = -2.0 * rbar
    gradient_map = np.hstack([gx, gr, gp, gs])
    gradient_offset = 2.0 * suq @ sd
    return CondensedPositionQp(hessian, np.ascontiguousarray(gradient_map), gradient_offset,
                               constraint, sx, su, sd, p)


# ---------------------------------------------------------------------------------------
# Controller
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PositionMpcOutput:
    """Attitude and thrust setpoint for the attitude MPC.

    Attributes
    ----------
    roll_rad, pitch_rad : float
        Body (FRD, ZYX Euler) roll and pitch setpoints, rad, within the command limit.
    yaw_rad : float
        Yaw setpoint, rad (the reference yaw; 0 by default as in the paper).
    thrust_n : float
        Collective thrust setpoint along body -z, N, in [0, max_thrust_n].
    status : str
        ``"optimal"`` or the reason for the fallback.
    solve_time_s : float
        Wall time of gradient build + QP solve (diagnostics only), s.
    fallback : bool
        True when the output is not this call's optimal solution.
    iterations : int or None
        Solver iterations.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_n: float
    status: str
    solve_time_s: float
    fallback: bool
    iterations: int | None = None


class PositionMpc:
    """Stateful wrapper: the QP, the previous input and plan, counters.

    Parameters
    ----------
    tuning : PositionMpcTuning
    mass_kg : float
        Vehicle mass used to convert thrust/mass to newtons.
    max_thrust_n : float
        Maximum total (collective) thrust, N (airframe: 4 x 6.0 N = 24 N).
    gravity_m_s2 : float
    backend : QpBackend, optional
        Solver; DAQP by default. Injected for tests.
    clock : callable, optional
        Wall-clock source for solve-time diagnostics (default ``time.perf_counter``);
        control never depends on it.
    condensed_qp : CondensedPositionQp, optional
        The QP already condensed by :func:`build_condensed_qp` with this ``tuning`` and
        ``gravity_m_s2`` (a rebuild condenses it in a gap between ticks,
        :func:`firmware_model.parameters.prepare_position_mpc`); built here when omitted.
    """

    def __init__(self, tuning: PositionMpcTuning, mass_kg: float, max_thrust_n: float,
                 gravity_m_s2: float = GRAVITY_M_S2, backend: QpBackend | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 condensed_qp: CondensedPositionQp | None = None) -> None:
        if not (math.isfinite(mass_kg) and mass_kg > 0):
            raise ConfigError("<PositionMpc>", "mass_kg", mass_kg, "must be > 0")
        if not (math.isfinite(max_thrust_n) and max_thrust_n > mass_kg * gravity_m_s2):
            raise ConfigError("<PositionMpc>", "max_thrust_n", max_thrust_n,
                              f"must exceed the weight {mass_kg * gravity_m_s2:.3f} N")
        self.tuning = tuning
        self.mass_kg = float(mass_kg)
        self.max_thrust_n = float(max_thrust_n)
        self.gravity_m_s2 = float(gravity_m_s2)
        self._clock = clock
        self.qp = build_condensed_qp(tuning, gravity_m_s2) if condensed_qp is None else condensed_qp
        hz, m = tuning.horizon_steps, N_INPUTS
        self._n_var = hz * m
        lim = tuning.roll_pitch_command_limit_rad
        self.input_lower = np.array([-lim, -lim, 0.0])
        self.input_upper = np.array([lim, lim, max_thrust_n / mass_kg])
        self.hover_input = np.array([0.0, 0.0, gravity_m_s2])
        n_rows = self.qp.constraint_matrix.shape[0]
        self._lower = np.concatenate([np.tile(self.input_lower, hz), np.zeros(n_rows)])
        self._upper = np.concatenate([np.tile(self.input_upper, hz), np.zeros(n_rows)])
        if tuning.rate_limits_as_hard_constraints:
            rate = np.tile(np.asarray(tuning.input_rate_values), hz)
            self._lower[self._n_var:] = -rate
            self._upper[self._n_var:] = rate
        self._rate = np.asarray(tuning.input_rate_values)
        self._backend: QpBackend = backend if backend is not None else DaqpBackend(
            tuning.max_solver_iterations, primal_tolerance=PRIMAL_TOLERANCE)
        self._backend.setup(self.qp.hessian, self.qp.constraint_matrix, self._lower, self._upper)
        # Gradient-map input vector, filled in place each step.
        self._z = np.zeros(self.qp.gradient_map.shape[1])
        self._iz_ref = N_STATES
        self._iz_prev = N_STATES + N_STATES * hz
        self._iz_uss = self._iz_prev + N_INPUTS
        self._times = np.zeros(4096)
        self._box_shifted = False
        self.reset()

    # -- state ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan and input (hover), and zero the counters."""
        self._u_prev = self.hover_input.copy()
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self._last_x0: np.ndarray | None = None
        self._last_yaw = 0.0
        self.solves = 0
        self.failures = 0
        self.fallbacks = 0
        self._n_times = 0

    def carry_state_from(self, other: "PositionMpc") -> None:
        """Take over the loop state of ``other`` (a rebuild with new weights/limits between ticks).

        Copies the input applied last call ``[roll_cmd (rad), pitch_cmd (rad), thrust/mass
        (m/s^2)]`` (the rate penalty/limit of the first move is measured against it), the
        plan and its age (for the fallback), the state and yaw of the last solve (for
        :meth:`last_prediction`) and the counters. Without it the first move would be
        measured against the hover input. The previous input and the plan are clipped into
        this tuning's input bounds (a lowered tilt limit applies at once); a plan of another
        horizon is dropped. Solve-time statistics start afresh.

        Parameters
        ----------
        other : PositionMpc
            The MPC being replaced; it is not modified.
        """
        self._u_prev = np.clip(other._u_prev, self.input_lower, self.input_upper)
        plan = other._plan
        if plan is not None and plan.shape == (self.tuning.horizon_steps, N_INPUTS):
            self._plan = np.clip(plan, self.input_lower, self.input_upper)
            self._plan_age = other._plan_age
            self._last_x0 = None if other._last_x0 is None else other._last_x0.copy()
        else:
            self._plan = None
            self._plan_age = 0
            self._last_x0 = None
        self._last_yaw = other._last_yaw
        self.solves = other.solves
        self.failures = other.failures
        self.fallbacks = other.fallbacks

    @property
    def stats(self) -> dict:
        """Counters and solve-time percentiles (µs) over the last 4096 calls."""
        t = self._times[:min(self._n_times, self._times.size)] * 1e6
        pct = (np.percentile(t, [50, 99]) if t.size else (float("nan"),) * 2)
        return {"solves": self.solves, "failures": self.failures, "fallbacks": self.fallbacks,
                "solve_p50_us": float(pct[0]), "solve_p99_us": float(pct[1]),
                "solve_max_us": float(t.max()) if t.size else float("nan")}

    @property
    def applied_input(self) -> np.ndarray:
        """The command in force: ``[phi_cmd (rad), theta_cmd (rad), a_T (m/s^2)]`` of the last call (a copy)."""
        return self._u_prev.copy()

    def last_plan(self) -> np.ndarray | None:
        """Input plan of the last optimal solve, shape (N, 3): [roll_cmd (rad),
        pitch_cmd (rad), thrust/mass (m/s^2)] (the fallback shifts along it), or None."""
        return None if self._plan is None else self._plan.copy()

    def last_prediction(self) -> np.ndarray | None:
        """Predicted states of the last optimal solve, world NED, shape (N+1, 8), or None."""
        if self._plan is None or self._last_x0 is None:
            return None
        x = self.qp.prediction_state @ self._last_x0 + self.qp.prediction_input @ \
            self._plan.ravel() + self.qp.prediction_offset
        traj = np.vstack([self._last_x0, x.reshape(-1, N_STATES)])
        c, s = math.cos(self._last_yaw), math.sin(self._last_yaw)
        out = traj.copy()
        for i in (0, 3):   # heading frame -> world: rotate by +yaw
            out[:, i] = c * traj[:, i] - s * traj[:, i + 1]
            out[:, i + 1] = s * traj[:, i] + c * traj[:, i + 1]
        return out

    # -- loop ----------------------------------------------------------------------
    def step(self, state: np.ndarray, ref_positions_ned_m: np.ndarray,
             ref_velocities_ned_m_s: np.ndarray, yaw_rad: float = 0.0,
             yaw_reference_rad: float = 0.0,
             disturbance_ned_m_s2: np.ndarray | None = None) -> PositionMpcOutput:
        """One MPC solve.

        With ``disturbance_ned_m_s2`` (an external acceleration ``d``, world NED, m/s², held
        over the horizon: :class:`~firmware_model.control.disturbance_observer.AccelerationDisturbanceObserver`)
        the model is ``dv/dt = ... + d`` and the steady-state targets ``(x_ss, u_ss)`` are
        recomputed from it: in the heading frame ``d`` is exactly a shift of the tilt states
        (``theta~ = theta - d_N/g``, ``phi~ = phi + d_E/g``) and of the inputs
        (``theta_cmd = theta_cmd~ + d_N/(g K_theta)``, ``phi_cmd = phi_cmd~ - d_E/(g K_phi)``,
        ``a_T = a_T~ + d_D``), so the same QP is solved in the shifted coordinates with the
        input box shifted by the same amounts — the optimum holds the reference with no offset
        against a constant ``d``, and the bounds still hold on the real commands. None: the
        paper's model (no disturbance), the same arithmetic as before.

        Parameters
        ----------
        state : ndarray, shape (8,)
            ``[p_NED (m), v_NED (m/s), roll (rad), pitch (rad)]``, measured.
        ref_positions_ned_m, ref_velocities_ned_m_s : ndarray, shape (N+1, 3)
            References at ``t + k Ts``, k = 0..N (sample 0 is now).
        yaw_rad : float
            Measured yaw, rad: the problem is solved in the heading frame of this yaw.
        yaw_reference_rad : float
            Yaw setpoint passed through to the output, rad.

        Returns
        -------
        PositionMpcOutput
            Never raises for bad numbers; non-finite inputs or a failed solve give the
            fallback output (see the module docstring).

        Raises
        ------
        ValueError
            Only for wrongly shaped arrays (a wiring bug).
        """
        hz = self.tuning.horizon_steps
        state = np.asarray(state, dtype=float)
        rp = np.asarray(ref_positions_ned_m, dtype=float)
        rv = np.asarray(ref_velocities_ned_m_s, dtype=float)
        if state.shape != (N_STATES,) or rp.shape != (hz + 1, 3) or rv.shape != (hz + 1, 3):
            raise ValueError(f"expected state (8,), references ({hz + 1}, 3); got "
                             f"{state.shape}, {rp.shape}, {rv.shape}")
        yaw_out = float(yaw_reference_rad) if math.isfinite(yaw_reference_rad) else 0.0
        t0 = self._clock()
        if not (all_finite(state) and all_finite(rp)
                and all_finite(rv) and math.isfinite(yaw_rad)):
            return self._fallback(state, yaw_out, "non_finite_input", t0, None)

        # Heading frame: rotate horizontal vectors by -yaw.
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        x0 = state.copy()
        x0[0], x0[1] = c * state[0] + s * state[1], -s * state[0] + c * state[1]
        x0[3], x0[4] = c * state[3] + s * state[4], -s * state[3] + c * state[4]
        rph = rp.copy()
        rph[:, 0], rph[:, 1] = c * rp[:, 0] + s * rp[:, 1], -s * rp[:, 0] + c * rp[:, 1]
        rvh = rv.copy()
        rvh[:, 0], rvh[:, 1] = c * rv[:, 0] + s * rv[:, 1], -s * rv[:, 0] + c * rv[:, 1]
        state_refs, input_refs = steady_state_references(rph, rvh, self.tuning,
                                                         self.gravity_m_s2)
        u_prev = np.clip(self._u_prev, self.input_lower, self.input_upper)
        shift = None
        if disturbance_ned_m_s2 is not None:
            d = np.asarray(disturbance_ned_m_s2, dtype=float)
            if d.shape == (3,) and all_finite(d):
                g = self.gravity_m_s2
                dn, de = c * d[0] + s * d[1], -s * d[0] + c * d[1]
                x0[6] += de / g
                x0[7] -= dn / g
                shift = np.array([-de / (g * self.tuning.roll_gain), dn / (g * self.tuning.pitch_gain), d[2]])
                u_prev = u_prev - shift
        n_var = self._n_var
        if shift is not None:
            self._lower[:n_var] = np.tile(self.input_lower - shift, self.tuning.horizon_steps)
            self._upper[:n_var] = np.tile(self.input_upper - shift, self.tuning.horizon_steps)
            self._box_shifted = True
        elif self._box_shifted:
            self._lower[:n_var] = np.tile(self.input_lower, self.tuning.horizon_steps)
            self._upper[:n_var] = np.tile(self.input_upper, self.tuning.horizon_steps)
            self._box_shifted = False
        z = self._z
        z[:N_STATES] = x0
        z[self._iz_ref:self._iz_prev] = state_refs.ravel()
        z[self._iz_prev:self._iz_uss] = u_prev
        z[self._iz_uss:] = input_refs.ravel()
        f = self.qp.gradient_map @ z + self.qp.gradient_offset
        lower, upper = self._lower, self._upper
        if self.tuning.rate_limits_as_hard_constraints:
            # First move is measured against the input applied last call.
            n = self._n_var
            lower[n:n + N_INPUTS] = u_prev - self._rate
            upper[n:n + N_INPUTS] = u_prev + self._rate
        try:
            res = self._backend.solve(f, lower, upper)
        except Exception as exc:  # noqa: BLE001 — the loop must never raise on a solver bug
            res = QpResult(None, False, f"exception:{type(exc).__name__}")
        self.solves += 1
        if not res.optimal:
            self.failures += 1
            return self._fallback(state, yaw_out, f"solver:{res.status}", t0, res.iterations)
        sol = res.solution
        if sol is None or sol.shape != (self._n_var,) or not all_finite(sol):
            self.failures += 1
            return self._fallback(state, yaw_out, "non_finite_solution", t0, res.iterations)
        # DAQP meets bounds to its primal tolerance (1e-6); clip so they hold exactly.
        plan = sol.reshape(hz, N_INPUTS)
        if shift is not None:
            plan = plan + shift          # back to the real commands
        plan = np.clip(plan, self.input_lower, self.input_upper)
        self._plan = plan
        self._plan_age = 0
        self._last_x0 = x0
        self._last_yaw = float(yaw_rad)
        return self._emit(plan[0], state, yaw_out, "optimal", t0, False, res.iterations)

    # -- helpers -------------------------------------------------------------------
    def _fallback(self, state: np.ndarray, yaw_out: float, status: str, t0: float,
                  iterations: int | None) -> PositionMpcOutput:
        self.fallbacks += 1
        if self._plan is not None and self._plan_age + 1 < self._plan.shape[0]:
            self._plan_age += 1
            u = self._plan[self._plan_age]
        else:
            self._plan = None
            u = self.hover_input
        return self._emit(u, state, yaw_out, status, t0, True, iterations)

    def _emit(self, u: np.ndarray, state: np.ndarray, yaw_out: float, status: str, t0: float,
              fallback: bool, iterations: int | None) -> PositionMpcOutput:
        u = np.clip(u, self.input_lower, self.input_upper)
        self._u_prev = u.copy()
        thrust = self.mass_kg * float(u[2])
        if self.tuning.tilt_compensation and math.isfinite(state[6]) and math.isfinite(state[7]):
            # The model's a_T is the vertical component; the tilted rotor disc delivers
            # a_T cos(phi) cos(theta) vertically (mav_control_rw does the same division).
            thrust /= max(math.cos(state[6]) * math.cos(state[7]), _MIN_TILT_COSINE)
        thrust = min(max(thrust, 0.0), self.max_thrust_n)
        dt = self._clock() - t0
        self._times[self._n_times % self._times.size] = dt
        self._n_times += 1
        return PositionMpcOutput(float(u[0]), float(u[1]), yaw_out, thrust, status, dt,
                                 fallback, iterations)
