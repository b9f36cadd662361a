"""Switching attitude MPC (the inner loop of the paper's control scheme, 100 Hz).

Model (paper, Sec. "Control Structure"; body FRD, ZYX Euler angles, linearised at hover)::

    x = [phi, theta, psi, dphi, dtheta, dpsi, tau_x, tau_y, tau_z]   (rad, rad/s, N·m)
    u = tau_d = [tau_x_d, tau_y_d, tau_z_d]                          (N·m)

    d(eta)/dt   = deta                      (Euler rates, as the paper's linearisation)
    d(deta)/dt  = I^-1 tau                  I = diag(Ixx, Iyy, Izz) of the active model
    d(tau)/dt   = (tau_d - tau) / tau_alpha (first-order torque lag)

discretised exactly (zero-order hold, :func:`discretise_attitude_model`) at ``Ts``.

**Units.** The input ``u`` is read in N·m (not normalised): ``|u| <= 0.1 N·m`` and
``|du| <= 0.03 N·m`` per step are physical torque limits and ``R`` weighs (N·m)^2. The
paper's reported tracking torques "under 0.02" are consistent with that reading.

Cost (paper eq. (mpc)), with ``U = [u_0 .. u_{Nc-1}]`` (36 variables) and the inputs held
after the control horizon (``u_k = u_{Nc-1}`` for ``Nc <= k < Np``)::

    J = sum_{k=1}^{Np} (x*_k - x_k)' Q (x*_k - x_k) + sum_{k=0}^{Np-1} u_k' R u_k

so the held last move is weighted ``Np - Nc + 1`` times, as it acts for that many steps.
The reference ``x*`` has zero torques. With ``reference_time_constant_s = 0`` (the paper
read literally) it is the attitude setpoint ``[phi*, theta*, psi*]`` held over the horizon
with zero rates; with the paper's Q (rates weighted twice the angles over 0.4 s) the
closed loop then creeps (dominant time constant ~5.4 s, measured). With
``reference_time_constant_s > 0`` (the tuning file: 0.1 s) ``x*_k`` follows a first-order
path from the measured angles to the setpoint, with matching Euler-rate references, and
the small-signal loop gets that time constant. Constraints::

    |u_k| <= torque_limit_nm                                 k = 0..Nc-1
    |u_k - u_{k-1}| <= torque_rate_limit_nm, u_{-1} = input applied at the previous tick
    x_min <= x_k <= x_max  (only for states listed in state_bounds; off by default)

The rate limit after ``Nc`` holds trivially (the input is held). State bounds are hard
as in the paper: if the current state makes them infeasible, the tick uses the fallback.

**QP.** Condensed into ``0.5 U'HU + f'U``; one QP per formation is built at start-up (the
constraint matrix is the same for every formation; only ``H`` and the gradient map
change). Online only vectors change: ``f = F [x0; r]`` with the precomputed 36x12 map
``F`` (which also carries the reference path), the first rate row's bounds
(``u_prev +- rate``) and, if state bounds are on, their bounds (``x_min - Sx x0``).

**Switching.** :meth:`AttitudeMpc.select_formation` swaps to the formation's prebuilt QP
(its own solver instance, so each mode keeps its warm start), as the paper's switching
signal ``t_f``. With ``model_mode: lpv`` the model is instead scheduled on the *measured*
arm angles through ``inertia_fn(arm_angles_rad) -> (Ixx, Iyy, Izz)``: at the start of a
tick (never mid-solve) the QP is replaced when some principal inertia differs from the
active model's by more than ``lpv_inertia_rebuild_tolerance`` (relative, default 2 %),
first by a prebuilt formation QP within that tolerance, otherwise by a freshly built one.
A 2 % inertia error changes the predicted angular acceleration by 2 %, well inside the
robustness of the loop; the number of rebuilds per arm motion is about
``ln(I_end / I_start) / ln(1 + tol)`` for the most-changing axis (~45 for Iyy from X to H),
i.e. up to one per tick during a fast fold, each ~0.5 ms (condensing + solver setup).

**Torque estimate.** Torque is not measured: the MPC propagates its own applied command
through the discretised lag, ``tau_{k+1} = a tau_k + (1 - a) u_k`` with
``a = exp(-Ts / tau_alpha)``.

**Yaw.** The yaw error is wrapped to (-pi, pi]: the reference is replaced by
``psi + wrap(psi* - psi)``, so a reference and a measurement that differ by 2 pi ask for
no torque.

**Failures.** A non-optimal status, an exception in the backend or a non-finite solution
(or non-finite inputs to ``step``) never raise and never output NaN: the previous optimal
plan is shifted by one step per failed tick; when it is used up (after ``Nc - 1`` ticks)
the torque goes to zero, approached at the rate limit so the actuator rate constraint
still holds. Failures (solver) and fallbacks (outputs that are not this tick's optimum)
are counted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from firmware_model.control.matrix_functions import expm   # build time only: discretisation (numpy; no scipy in the process)

from firmware_model.control.qp_backends import (
    BackendFactory,
    QpBackend,
    QpProblem,
    QpResult,
    make_backend_factory,
)
from foldquad_core.config import CONFIGS_DIR, ConfigError, Section, load_yaml
from foldquad_core.tunables import Param, read_section, tunable, validate
from foldquad_core.finite import all_finite

#: Default tuning file.
DEFAULT_TUNING_PATH = CONFIGS_DIR / "tuning" / "attitude_mpc.yaml"

#: Number of model states and inputs.
N_STATES = 9
N_INPUTS = 3

#: State names (also the keys of ``state_bounds`` in the tuning file), in state order.
STATE_NAMES = ("roll_rad", "pitch_rad", "yaw_rad", "roll_rate_rad_s", "pitch_rate_rad_s",
               "yaw_rate_rad_s", "torque_x_nm", "torque_y_nm", "torque_z_nm")

#: Formation inertias from the paper's CAD table (kg·m², principal axes FRD).
PAPER_FORMATION_INERTIAS_KGM2: Mapping[str, tuple[float, float, float]] = {
    "X": (0.004233, 0.004380, 0.007834),
    "H": (0.005885, 0.001812, 0.006918),
    "Y": (0.005042, 0.003096, 0.007369),
    "T": (0.003654, 0.003917, 0.006792),
}


# ---------------------------------------------------------------------------------------
# Tuning
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AttitudeMpcTuning:
    """Validated attitude-MPC parameters (see ``configs/tuning/attitude_mpc.yaml``).

    Attributes
    ----------
    sample_time_s : float
        MPC step Ts, s (paper 0.01 s).
    prediction_horizon_steps : int
        Np (paper 40).
    control_horizon_steps : int
        Nc <= Np (paper 12); inputs are held after Nc.
    torque_time_constant_s : float
        tau_alpha of the torque lag, s (default 0.025 s, the plant's motor time constant).
    state_weights : tuple of 9 float
        Diagonal of Q: rad^-2 (3), (rad/s)^-2 (3), (N·m)^-2 (3).
    input_weights : tuple of 3 float
        Diagonal of R, (N·m)^-2, all > 0.
    torque_limit_nm : tuple of 3 float
        |u_i| bound, N·m.
    torque_rate_limit_nm : tuple of 3 float
        |u_k - u_{k-1}| bound per step of ``sample_time_s``, N·m.
    state_bounds : tuple of (str, float, float)
        ``(state_name, lower, upper)`` hard bounds on predicted states x_1..x_Np, in the
        state's unit; empty (off) by default.
    model_mode : str
        ``"switching"`` (formation models selected by name) or ``"lpv"`` (scheduled on
        measured arm angles).
    lpv_inertia_rebuild_tolerance : float
        Relative inertia change that triggers a model change in LPV mode.
    initial_formation : str
        Formation active after construction.
    backend : str
        ``"daqp"`` or ``"osqp"``.
    max_solver_iterations : int
        DAQP active-set iteration limit.
    osqp_eps_abs, osqp_eps_rel : float
        OSQP tolerances (polishing is always on).
    osqp_max_iterations : int
    reference_time_constant_s : float
        Time constant of the reference trajectory x*_k over the horizon, s. 0 = the
        attitude setpoint held over the horizon with zero rate references (a step). > 0:
        x*_k follows a first-order path from the measured angles to the setpoint, with the
        matching Euler-rate references, so Q on the rates damps deviations from that path
        instead of penalising the motion itself (see the tuning file).
    """

    sample_time_s: float = tunable(0.01, unit="s", min=0.0, min_exclusive=True, max=1.0,
                                   description="attitude MPC step Ts")
    prediction_horizon_steps: int = tunable(40, unit="", min=1, max=500,
                                            description="attitude MPC prediction horizon Np")
    control_horizon_steps: int = tunable(12, unit="", min=1, max=500,
                                         description="attitude MPC control horizon Nc (<= Np)")
    torque_time_constant_s: float = tunable(
        0.025, unit="s", min=0.005, max=0.5, param="MPC_ATT_TAU_T",
        description="attitude MPC torque lag time constant tau_alpha")
    state_weights: tuple[float, ...] = tunable(
        (40.0, 40.0, 40.0, 80.0, 80.0, 80.0, 0.1, 0.1, 0.1), length=N_STATES, min=0.0, max=1e5,
        unit="1/rad^2, s^2/rad^2, 1/(N m)^2", description="attitude MPC diagonal of Q",
        param=(Param("MPC_ATT_Q_ROLL", (0,), "1/rad^2", "attitude MPC weight Q on roll"),
               Param("MPC_ATT_Q_PITCH", (1,), "1/rad^2", "attitude MPC weight Q on pitch"),
               Param("MPC_ATT_Q_YAW", (2,), "1/rad^2", "attitude MPC weight Q on yaw"),
               Param("MPC_ATT_Q_ROLLR", (3,), "s^2/rad^2", "attitude MPC weight Q on the roll rate"),
               Param("MPC_ATT_Q_PITCHR", (4,), "s^2/rad^2", "attitude MPC weight Q on the pitch rate"),
               Param("MPC_ATT_Q_YAWR", (5,), "s^2/rad^2", "attitude MPC weight Q on the yaw rate"),
               Param("MPC_ATT_Q_TAU", (6, 7, 8), "1/(N m)^2",
                     "attitude MPC weight Q on the torque states (3 axes)")))
    input_weights: tuple[float, ...] = tunable(
        (80.0, 80.0, 120.0), length=N_INPUTS, min=1e-3, max=1e5, unit="1/(N m)^2",
        description="attitude MPC diagonal of R",
        param=(Param("MPC_ATT_R_ROLL", (0,), description="attitude MPC weight R on the roll torque"),
               Param("MPC_ATT_R_PITCH", (1,), description="attitude MPC weight R on the pitch torque"),
               Param("MPC_ATT_R_YAW", (2,), description="attitude MPC weight R on the yaw torque")))
    torque_limit_nm: tuple[float, ...] = tunable(
        (0.1, 0.1, 0.1), length=N_INPUTS, min=0.005, max=1.0, unit="N m",
        description="attitude MPC torque limit |u| (3 axes)",
        param=Param("MPC_ATT_TAU_MAX", (0, 1, 2)))
    torque_rate_limit_nm: tuple[float, ...] = tunable(
        (0.03, 0.03, 0.03), length=N_INPUTS, min=0.001, max=1.0, unit="N m",
        description="attitude MPC torque change limit per 0.01 s step (3 axes)",
        param=Param("MPC_ATT_DTAU_MAX", (0, 1, 2)))
    state_bounds: tuple[tuple[str, float, float], ...] = ()
    model_mode: str = tunable("switching", unit="", choices=("switching", "lpv"),
                              description="attitude MPC model: formation models by name, or scheduled "
                                          "on the measured arm angles")
    lpv_inertia_rebuild_tolerance: float = tunable(
        0.02, unit="", min=0.0, min_exclusive=True, max=0.5,
        description="relative inertia change that rebuilds the LPV model")
    initial_formation: str = tunable("X", unit="", description="formation active after construction")
    backend: str = tunable("daqp", unit="", choices=("daqp", "osqp"), description="attitude MPC QP solver")
    max_solver_iterations: int = tunable(1000, unit="", min=1, max=1_000_000,
                                         description="DAQP active-set iteration limit")
    osqp_eps_abs: float = tunable(1e-10, unit="", min=0.0, min_exclusive=True, max=1e-2,
                                  description="OSQP absolute tolerance")
    osqp_eps_rel: float = tunable(1e-10, unit="", min=0.0, max=1e-2, description="OSQP relative tolerance")
    osqp_max_iterations: int = tunable(20000, unit="", min=1, max=10_000_000,
                                       description="OSQP iteration limit")
    reference_time_constant_s: float = tunable(
        0.0, unit="s", min=0.0, max=2.0, param="MPC_ATT_REF_T",
        description="attitude MPC reference path time constant (0 = step)")

    def __post_init__(self) -> None:
        # Programmatic construction and dataclasses.replace are checked like the YAML path.
        validate(self)
        if self.control_horizon_steps > self.prediction_horizon_steps:
            raise ConfigError("<AttitudeMpcTuning>", "control_horizon_steps", self.control_horizon_steps,
                              f"must be <= prediction_horizon_steps ({self.prediction_horizon_steps})")
        object.__setattr__(self, "state_bounds",
                           _check_state_bounds(self.state_bounds, "<AttitudeMpcTuning>", "state_bounds"))


def _check_state_bounds(bounds: object, file: str, key: str) -> tuple[tuple[str, float, float], ...]:
    """``((state_name, lower, upper), ...)`` in state order, each finite with lower < upper."""
    if isinstance(bounds, dict):
        items = [(k, v) for k, v in bounds.items()]
    elif isinstance(bounds, Sequence) and not isinstance(bounds, (str, bytes)):
        items = []
        for b in bounds:
            if isinstance(b, (str, bytes)) or not isinstance(b, Sequence) or len(b) != 3:
                raise ConfigError(file, key, b, "expected (state_name, lower, upper)")
            items.append((b[0], [b[1], b[2]]))
    else:
        raise ConfigError(file, key, bounds, "expected a mapping state_name: [lower, upper]")
    sec = Section({k: v for k, v in items}, file, key)
    sec.check_known(STATE_NAMES)
    out = []
    for name in STATE_NAMES:      # state order, so the QP rows do not depend on YAML order
        if sec.has(name):
            lo, hi = sec.floats(name, 2)
            if not lo < hi:
                raise sec.error(name, [lo, hi], "lower bound must be < upper bound")
            out.append((name, lo, hi))
    return tuple(out)


def tuning_from_section(sec: Section) -> AttitudeMpcTuning:
    """Build an :class:`AttitudeMpcTuning` from an ``attitude_mpc`` config section."""
    values = read_section(AttitudeMpcTuning, sec, extra_keys=("state_bounds",))
    raw_bounds = sec.raw("state_bounds", {})
    values["state_bounds"] = _check_state_bounds({} if raw_bounds is None else raw_bounds, sec.file,
                                                 sec.key("state_bounds"))
    if values["control_horizon_steps"] > values["prediction_horizon_steps"]:
        raise sec.error("control_horizon_steps", values["control_horizon_steps"],
                        f"must be <= {values['prediction_horizon_steps']}")
    return AttitudeMpcTuning(**values)


def load_attitude_mpc_tuning(path: str | Path = DEFAULT_TUNING_PATH) -> AttitudeMpcTuning:
    """Load the ``attitude_mpc`` section of a tuning YAML file.

    Raises
    ------
    ConfigError
        Naming the file, key and bad value.
    """
    root = load_yaml(path)
    root.check_known(("attitude_mpc",))
    return tuning_from_section(root.section("attitude_mpc"))


# ---------------------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------------------
def _check_inertia(inertia_kgm2: Sequence[float] | np.ndarray, where: str) -> np.ndarray:
    j = np.asarray(inertia_kgm2, dtype=float)
    if j.shape != (3,) or not np.all(np.isfinite(j)) or np.any(j <= 0.0):
        raise ConfigError("<AttitudeMpc>", where, inertia_kgm2,
                          "expected 3 finite principal inertias > 0 (kg m^2)")
    return j


def continuous_attitude_model(inertia_kgm2: Sequence[float] | np.ndarray,
                              torque_time_constant_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time linear attitude model ``dx/dt = Ac x + Bc u`` (module docstring).

    Parameters
    ----------
    inertia_kgm2 : array_like, shape (3,)
        Principal inertias Ixx, Iyy, Izz, kg·m².
    torque_time_constant_s : float
        tau_alpha, s.

    Returns
    -------
    Ac : ndarray, shape (9, 9)
    Bc : ndarray, shape (9, 3)
        Per N·m of torque demand.
    """
    j = _check_inertia(inertia_kgm2, "inertia_kgm2")
    if not (math.isfinite(torque_time_constant_s) and torque_time_constant_s > 0):
        raise ConfigError("<AttitudeMpc>", "torque_time_constant_s", torque_time_constant_s,
                          "must be > 0")
    ac = np.zeros((N_STATES, N_STATES))
    ac[0:3, 3:6] = np.eye(3)
    ac[3:6, 6:9] = np.diag(1.0 / j)
    ac[6:9, 6:9] = -np.eye(3) / torque_time_constant_s
    bc = np.zeros((N_STATES, N_INPUTS))
    bc[6:9, :] = np.eye(3) / torque_time_constant_s
    return ac, bc


def discretise_attitude_model(inertia_kgm2: Sequence[float] | np.ndarray,
                              torque_time_constant_s: float, sample_time_s: float
                              ) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of :func:`continuous_attitude_model`.

    The augmented matrix ``[[Ac, Bc], [0, 0]] * Ts`` is exponentiated, so the torque
    demand is held constant over the step.

    Parameters
    ----------
    inertia_kgm2 : array_like, shape (3,)
        kg·m².
    torque_time_constant_s : float
        s.
    sample_time_s : float
        Ts, s.

    Returns
    -------
    A : ndarray, shape (9, 9)
    B : ndarray, shape (9, 3)
    """
    if not (math.isfinite(sample_time_s) and sample_time_s > 0):
        raise ConfigError("<AttitudeMpc>", "sample_time_s", sample_time_s, "must be > 0")
    ac, bc = continuous_attitude_model(inertia_kgm2, torque_time_constant_s)
    n, m = N_STATES, N_INPUTS
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = ac
    aug[:n, n:] = bc
    e = expm(aug * sample_time_s)
    return e[:n, :n].copy(), e[:n, n:].copy()


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi), rad."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


# ---------------------------------------------------------------------------------------
# Condensed QP
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CondensedAttitudeQp:
    """The condensed QP of one model: ``min 0.5 U'HU + f'U`` (arrays read-only).

    ``f = gradient_map @ [x0 (9); r (3)]`` with ``r = [phi*, theta*, psi*]`` (rad).

    Attributes
    ----------
    inertia_kgm2 : ndarray, shape (3,)
        Model inertia, kg·m².
    a, b : ndarray, shapes (9, 9), (9, 3)
        Discrete model.
    hessian : ndarray, shape (3Nc, 3Nc)
    gradient_map : ndarray, shape (3Nc, 12)
    prediction_state : ndarray, shape (9Np, 9)
        ``Sx``: stacked predicted states ``X = [x_1 .. x_Np] = Sx x0 + Su U``.
    prediction_input : ndarray, shape (9Np, 3Nc)
        ``Su`` (includes holding the input after Nc).
    constraint_matrix : ndarray, shape (3Nc + Np * n_bounded, 3Nc)
        Rate rows ``u_k - u_{k-1}``, then the state-bound rows (rows of ``Su``).
    state_bound_map : ndarray, shape (Np * n_bounded, 9)
        Rows of ``Sx`` of the bounded states (their bounds are shifted by it online).
    """

    inertia_kgm2: np.ndarray
    a: np.ndarray
    b: np.ndarray
    hessian: np.ndarray
    gradient_map: np.ndarray
    prediction_state: np.ndarray
    prediction_input: np.ndarray
    constraint_matrix: np.ndarray
    state_bound_map: np.ndarray


def build_condensed_attitude_qp(tuning: AttitudeMpcTuning,
                                inertia_kgm2: Sequence[float] | np.ndarray
                                ) -> CondensedAttitudeQp:
    """Condense the horizon of one model into a dense QP (see the module docstring).

    Parameters
    ----------
    tuning : AttitudeMpcTuning
    inertia_kgm2 : array_like, shape (3,)
        kg·m².

    Returns
    -------
    CondensedAttitudeQp
    """
    j = _check_inertia(inertia_kgm2, "inertia_kgm2")
    a, b = discretise_attitude_model(j, tuning.torque_time_constant_s, tuning.sample_time_s)
    n, m = N_STATES, N_INPUTS
    hp, hc = tuning.prediction_horizon_steps, tuning.control_horizon_steps
    nv = m * hc
    sx = np.empty((n * hp, n))
    su = np.empty((n * hp, nv))
    # Recursion over the horizon: x_{k+1} = A x_k + B u_{min(k, Nc-1)}.
    ps = np.eye(n)
    pu = np.zeros((n, nv))
    for k in range(hp):
        ps = a @ ps
        pu = a @ pu
        jj = min(k, hc - 1)
        pu[:, m * jj:m * (jj + 1)] += b
        sx[n * k:n * (k + 1)] = ps
        su[n * k:n * (k + 1)] = pu
    qdiag = np.tile(np.asarray(tuning.state_weights), hp)
    rdiag = np.tile(np.asarray(tuning.input_weights), hc)
    rdiag[m * (hc - 1):] *= hp - hc + 1          # the held last move acts Np - Nc + 1 times
    suq = su.T * qdiag                           # Su' Qbar without forming Qbar
    hessian = 2.0 * (suq @ su + np.diag(rdiag))
    hessian = 0.5 * (hessian + hessian.T)
    # Reference trajectory X* = E0 x0 + Er r (stacked 9Np). With tau_ref = 0 the angles are
    # held at r with zero rate references; with tau_ref > 0, eta*_k = r + a^k (eta0 - r) and
    # d(eta*)/dt_k = a^k (r - eta0) / tau_ref, a = exp(-Ts / tau_ref), k = 1..Np.
    eref = np.zeros((n * hp, 3))
    e0 = np.zeros((n * hp, n))
    tau_ref = tuning.reference_time_constant_s
    decay = math.exp(-tuning.sample_time_s / tau_ref) if tau_ref > 0.0 else 0.0
    eye3 = np.eye(3)
    for k in range(hp):
        ak = decay ** (k + 1)
        eref[n * k:n * k + 3] = (1.0 - ak) * eye3
        e0[n * k:n * k + 3, 0:3] = ak * eye3
        if tau_ref > 0.0:
            eref[n * k + 3:n * k + 6] = (ak / tau_ref) * eye3
            e0[n * k + 3:n * k + 6, 0:3] = -(ak / tau_ref) * eye3
    gradient_map = np.hstack([2.0 * suq @ (sx - e0), -2.0 * suq @ eref])
    diff = np.eye(nv) - np.eye(nv, k=-m)         # (D U)_k = u_k - u_{k-1}; u_{-1} in bounds
    bounded = [STATE_NAMES.index(name) for name, _, _ in tuning.state_bounds]
    sel = np.array([n * k + i for i in bounded for k in range(hp)], dtype=int)
    constraint = np.vstack([diff, su[sel]]) if sel.size else diff
    sbmap = sx[sel] if sel.size else np.zeros((0, n))
    arrays = [j, a, b, hessian, np.ascontiguousarray(gradient_map), sx, su,
              np.ascontiguousarray(constraint), np.ascontiguousarray(sbmap)]
    for arr in arrays:
        arr.setflags(write=False)
    return CondensedAttitudeQp(*arrays)


# ---------------------------------------------------------------------------------------
# Controller
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AttitudeMpcOutput:
    """Torque demand for the mixer.

    Attributes
    ----------
    torque_nm : ndarray, shape (3,)
        Body FRD torque demand ``[tau_x, tau_y, tau_z]``, N·m, finite, within the torque
        and rate limits.
    status : str
        ``"optimal"`` or the reason for the fallback.
    solve_time_s : float
        Wall time of the whole ``step`` (diagnostics only), s.
    fallback : bool
        True when the torque is not this tick's optimal solution.
    iterations : int or None
        Solver iterations.
    """

    torque_nm: np.ndarray
    status: str
    solve_time_s: float
    fallback: bool
    iterations: int | None = None


class _ModelQp:
    """One model's condensed QP and the solver instance set up with it.

    ``offset_map`` / ``offset_bound_map``: the gradient and state-bound maps of a known input
    offset over the horizon (:func:`input_offset_maps`), built the first time a tick passes
    offsets (the morphing preview), then kept with the model.
    """

    __slots__ = ("name", "qp", "backend", "offset_map", "offset_bound_map")

    def __init__(self, name: str, qp: CondensedAttitudeQp, backend: QpBackend) -> None:
        self.name = name
        self.qp = qp
        self.backend = backend
        self.offset_map: np.ndarray | None = None
        self.offset_bound_map: np.ndarray | None = None


def input_offset_maps(tuning: AttitudeMpcTuning, qp: CondensedAttitudeQp) -> tuple[np.ndarray, np.ndarray]:
    """The condensed maps of a known input offset ``v_k`` over the whole prediction horizon.

    With ``x_{k+1} = A x_k + B (u_k + v_k)`` (``v_k`` known, one per step of the horizon,
    ``k = 0..Np-1``: the morphing preview's torque the motors' lag leaves out), the stacked
    states are ``X = Sx x0 + Su U + Sv V`` with ``Sv`` block-lower-triangular
    (block ``(k, j) = A^(k-j) B``, ``j <= k``). The cost's gradient gains ``Gv V`` with
    ``Gv = 2 Su' Qbar Sv`` (the reference does not depend on ``V``) and the state-bound rows
    shift by ``Sv[sel] V``; the Hessian and constraint matrix are unchanged, so the same QP
    (and solver set-up) is solved with a different gradient.

    ``R`` weighs the torque the motors produce, ``u_k + v_k`` (as the torque observer's
    ``u + d``): ``sum_k R (u_k + v_k)^2`` adds ``2 R v_k`` to the gradient of ``u_k`` (``k < Nc-1``)
    and ``2 R sum_{k >= Nc-1} v_k`` to the held last move's, so a constant offset is answered with
    ``u = -v`` (the feed-forward costs nothing; without this term ``R`` would hold it back).

    Returns
    -------
    gradient_map : ndarray, shape (3Nc, 3Np)
    bound_map : ndarray, shape (Np * n_bounded, 3Np)
    """
    n, m = N_STATES, N_INPUTS
    hp = tuning.prediction_horizon_steps
    q = np.asarray(tuning.state_weights)
    su = qp.prediction_input
    # Gv's block j = 2 sum_{k>=j} Su_k' Q A^(k-j) B = 2 W_j B, with W_j = Su_j' Q + W_{j+1} A
    # (backward, Np small products instead of forming the 9Np x 3Np Sv)
    gv = np.empty((su.shape[1], m * hp))
    w = np.zeros((su.shape[1], n))
    for j in range(hp - 1, -1, -1):
        w = su[n * j:n * (j + 1)].T * q + w @ qp.a
        gv[:, m * j:m * (j + 1)] = 2.0 * (w @ qp.b)
    hc = tuning.control_horizon_steps
    r2 = 2.0 * np.diag(np.asarray(tuning.input_weights, dtype=float))
    for j in range(hp):
        i = min(j, hc - 1)
        gv[m * i:m * (i + 1), m * j:m * (j + 1)] += r2
    bounded = [STATE_NAMES.index(name) for name, _, _ in tuning.state_bounds]
    if not bounded:
        return gv, np.zeros((0, m * hp))
    powers = [qp.b]                                   # A^i B, i = 0..Np-1
    for _ in range(hp - 1):
        powers.append(qp.a @ powers[-1])
    bmap = np.zeros((len(bounded) * hp, m * hp))      # rows of Sv of the bounded states, as state_bound_map
    for r, (i, k) in enumerate((i, k) for i in bounded for k in range(hp)):
        for j in range(k + 1):
            bmap[r, m * j:m * (j + 1)] = powers[k - j][i]
    return gv, bmap


class AttitudeMpc:
    """Stateful switching attitude MPC: prebuilt QPs, torque estimate, plan, counters.

    Parameters
    ----------
    tuning : AttitudeMpcTuning
    formation_inertias_kgm2 : mapping of str to 3 floats
        Principal inertias (kg·m²) of each formation, e.g.
        :data:`PAPER_FORMATION_INERTIAS_KGM2`. One QP is built per entry.
    inertia_fn : callable, optional
        ``inertia_fn(arm_angles_rad: ndarray (4,)) -> ndarray (3,)`` (kg·m²); required
        when ``tuning.model_mode == "lpv"``.
    backend : str or callable, optional
        Backend name (``"daqp"``, ``"osqp"``) or a factory returning a fresh
        :class:`~firmware_model.control.qp_backends.QpBackend` (called once per QP built; tests
        inject failing backends this way). Default: ``tuning.backend``.
    clock : callable, optional
        Wall-clock source for ``solve_time_s`` (default ``time.perf_counter``); the control
        law never depends on it.
    condensed_qps : mapping of str to CondensedAttitudeQp, optional
        QPs already condensed by :func:`build_condensed_attitude_qp` with this ``tuning``
        and these inertias, per formation (a rebuild condenses them one per gap between
        ticks, :func:`firmware_model.parameters.prepare_attitude_mpc`); the rest are built
        here. Only the solver set-up is then left to the constructor (~0.1 ms a formation).

    Raises
    ------
    ConfigError
        For bad inertias, an unknown initial formation or a missing ``inertia_fn``.
    """

    def __init__(self, tuning: AttitudeMpcTuning,
                 formation_inertias_kgm2: Mapping[str, Sequence[float]],
                 inertia_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                 backend: str | BackendFactory | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 condensed_qps: Mapping[str, CondensedAttitudeQp] | None = None) -> None:
        self.tuning = tuning
        self._clock = clock
        if not formation_inertias_kgm2:
            raise ConfigError("<AttitudeMpc>", "formation_inertias_kgm2",
                              formation_inertias_kgm2, "at least one formation is needed")
        if tuning.initial_formation not in formation_inertias_kgm2:
            raise ConfigError("<AttitudeMpc>", "initial_formation", tuning.initial_formation,
                              f"not a known formation ({', '.join(formation_inertias_kgm2)})")
        if tuning.model_mode == "lpv" and inertia_fn is None:
            raise ConfigError("<AttitudeMpc>", "inertia_fn", None,
                              "model_mode lpv needs an inertia_fn(arm_angles_rad)")
        self._inertia_fn = inertia_fn
        if backend is None or isinstance(backend, str):
            self._factory = make_backend_factory(
                backend or tuning.backend, max_iterations=tuning.max_solver_iterations,
                osqp_eps_abs=tuning.osqp_eps_abs, osqp_eps_rel=tuning.osqp_eps_rel,
                osqp_max_iterations=tuning.osqp_max_iterations)
        else:
            self._factory = backend
        m, hc = N_INPUTS, tuning.control_horizon_steps
        self._nv = m * hc
        self._limit = np.asarray(tuning.torque_limit_nm, dtype=float)
        self._rate = np.asarray(tuning.torque_rate_limit_nm, dtype=float)
        hp = tuning.prediction_horizon_steps
        sb_lo = np.repeat([lo for _, lo, _ in tuning.state_bounds], hp)
        sb_hi = np.repeat([hi for _, _, hi in tuning.state_bounds], hp)
        self._sb_lo = np.asarray(sb_lo, dtype=float)
        self._sb_hi = np.asarray(sb_hi, dtype=float)
        self._n_sb = self._sb_lo.size
        # Bounds in the stacked convention: [box (3Nc); rate rows (3Nc); state rows].
        self._lower = np.concatenate([np.tile(-self._limit, hc), np.tile(-self._rate, hc),
                                      self._sb_lo])
        self._upper = np.concatenate([np.tile(self._limit, hc), np.tile(self._rate, hc),
                                      self._sb_hi])
        self._rate_list = self._rate.tolist()
        self._limit_list = self._limit.tolist()
        self._plan_lower = np.tile(-self._limit, hc)
        self._plan_upper = np.tile(self._limit, hc)
        self._sol_shape = (self._nv,)
        # In-place views of the bounds that change online.
        nv = self._nv
        self._lower_first_rate = self._lower[nv:nv + N_INPUTS]
        self._upper_first_rate = self._upper[nv:nv + N_INPUTS]
        self._lower_state_rows = self._lower[2 * nv:]
        self._upper_state_rows = self._upper[2 * nv:]
        self._lpv = tuning.model_mode == "lpv"
        self._models: dict[str, _ModelQp] = {}
        for name, inertia in formation_inertias_kgm2.items():
            j = _check_inertia(inertia, f"formation_inertias_kgm2.{name}")
            given = None if condensed_qps is None else condensed_qps.get(str(name))
            if given is not None and not np.array_equal(given.inertia_kgm2, j):
                raise ConfigError("<AttitudeMpc>", f"condensed_qps.{name}", given.inertia_kgm2.tolist(),
                                  f"condensed for another inertia than {j.tolist()} kg m^2")
            self._models[str(name)] = self._build(str(name), j, given)
        self._active = self._models[tuning.initial_formation]
        self._formation = tuning.initial_formation
        a = math.exp(-tuning.sample_time_s / tuning.torque_time_constant_s)
        self._torque_decay = a
        self._z = np.zeros(N_STATES + 3)
        self._last_gradient = np.zeros(self._nv)
        self._times = np.zeros(4096)
        self._box_shifted = False
        # the torque disturbance tiled over the control horizon (one broadcast write per tick; its
        # (Nc, 3) view) and the unshifted box, for the shifted bounds of a disturbance-fed step
        self._dist_tiled = np.zeros(self._nv)
        self._dist_rows = self._dist_tiled.reshape(-1, N_INPUTS)
        self._lower_box = self._lower[:nv]
        self._upper_box = self._upper[:nv]
        self.reset()

    # -- construction helpers -------------------------------------------------------
    def _build(self, name: str, inertia: np.ndarray, qp: CondensedAttitudeQp | None = None) -> _ModelQp:
        if qp is None:
            qp = build_condensed_attitude_qp(self.tuning, inertia)
        backend = self._factory()
        lower, upper = self._lower.copy(), self._upper.copy()
        # Placeholder state-bound rows until the first step shifts them by Sx x0.
        backend.setup(qp.hessian, qp.constraint_matrix, lower, upper)
        return _ModelQp(name, qp, backend)

    # -- state ----------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the torque estimate, previous input and plan; zero all counters.

        The active formation/model is kept.
        """
        self._torque_est = np.zeros(N_INPUTS)
        self._u_prev = np.zeros(N_INPUTS)
        self._plan: np.ndarray | None = None
        self._plan_age = 0
        self.solves = 0
        self.failures = 0
        self.fallbacks = 0
        self.model_rebuilds = 0
        self.formation_switches = 0
        self.lpv_rejects = 0
        self.offset_rejects = 0
        self._n_times = 0

    def carry_state_from(self, other: "AttitudeMpc") -> None:
        """Take over the loop state of ``other`` (a rebuild with new weights/limits between ticks).

        Copies what :meth:`step` treats as "the previous tick": the torque estimate
        (shape (3,), N·m), the input applied last tick (N·m), the input plan and its age
        (for the fallback), the active model and the counters (a rebuild is not a restart).
        Without it the first move after a rebuild would be measured against zero input and
        zero torque, and the torque could step by the whole rate limit.

        * Active model: the same prebuilt formation; a scheduled LPV model of ``other`` is
          rebuilt here, on this tuning, from the same inertia (so the first tick does not
          predict with a formation model the arms are not in).
        * The previous input and the plan are clipped into this tuning's torque limit: a
          lowered limit applies at once (the box is a hard bound and wins over the rate
          bound, and the first QP stays feasible). A plan of another control horizon is
          dropped. The torque *estimate* is a physical quantity and is kept as it is.
        * Solve-time statistics start afresh (they describe this MPC's QPs).

        Parameters
        ----------
        other : AttitudeMpc
            The MPC being replaced; it is not modified.

        Raises
        ------
        ValueError
            If ``other``'s active formation has no prebuilt model here, or ``other`` runs a
            scheduled LPV model and this MPC is not in LPV mode (a wiring error).
        """
        name = other.formation
        if other._active is other._models.get(name):
            if name not in self._models:
                raise ValueError(f"formation {name!r} of the replaced MPC has no model here "
                                 f"(known: {', '.join(self._models)})")
            self._active = self._models[name]
        else:
            if not self._lpv:
                raise ValueError("the replaced MPC runs a scheduled LPV model; this one is not in LPV mode")
            self._active = self._build(name, np.array(other._active.qp.inertia_kgm2, dtype=float))
        self._torque_est = np.array(other._torque_est, dtype=float)
        self._u_prev = np.clip(other._u_prev, -self._limit, self._limit)
        plan = other._plan
        if plan is not None and plan.shape == (self.tuning.control_horizon_steps, N_INPUTS):
            self._plan = np.clip(plan, -self._limit, self._limit)
            self._plan_age = other._plan_age
        else:
            self._plan = None
            self._plan_age = 0
        self.solves = other.solves
        self.failures = other.failures
        self.fallbacks = other.fallbacks
        self.model_rebuilds = other.model_rebuilds
        self.formation_switches = other.formation_switches
        self.lpv_rejects = other.lpv_rejects
        self.offset_rejects = other.offset_rejects

    @property
    def formation(self) -> str:
        """Name of the active model: a formation name, or ``"lpv"`` for a scheduled model."""
        return self._active.name

    @property
    def formations(self) -> tuple[str, ...]:
        """Names of the prebuilt formation models."""
        return tuple(self._models)

    @property
    def active_qp(self) -> CondensedAttitudeQp:
        """Condensed QP (model, prediction matrices, Hessian) of the active model."""
        return self._active.qp

    @property
    def torque_estimate_nm(self) -> np.ndarray:
        """Internal estimate of the body torque, shape (3,), N·m (a copy)."""
        return self._torque_est.copy()

    @property
    def stats(self) -> dict:
        """Counters and ``step`` wall-time percentiles (µs) over the last 4096 calls."""
        t = self._times[:min(self._n_times, self._times.size)] * 1e6
        pct = np.percentile(t, [50, 99]) if t.size else (float("nan"),) * 2
        return {"solves": self.solves, "failures": self.failures, "fallbacks": self.fallbacks,
                "model_rebuilds": self.model_rebuilds,
                "formation_switches": self.formation_switches, "lpv_rejects": self.lpv_rejects,
                "solve_p50_us": float(pct[0]), "solve_p99_us": float(pct[1]),
                "solve_max_us": float(t.max()) if t.size else float("nan")}

    def last_plan(self) -> np.ndarray | None:
        """Input plan ``[u_0 .. u_{Nc-1}]`` of the last optimal solve, shape (Nc, 3), N·m."""
        return None if self._plan is None else self._plan.copy()

    def last_qp_problem(self) -> QpProblem:
        """The QP of the last solve attempt (copies; for reference checks and benchmarks)."""
        return QpProblem(np.array(self._active.qp.hessian), self._last_gradient.copy(),
                         np.array(self._active.qp.constraint_matrix), self._lower.copy(),
                         self._upper.copy())

    def prepare_input_offsets(self) -> None:
        """Build the input-offset maps of every prebuilt model now (:func:`input_offset_maps`,
        ~0.2 ms each), so the first tick with offsets does not pay for them."""
        for entry in self._models.values():
            if entry.offset_map is None:
                entry.offset_map, entry.offset_bound_map = input_offset_maps(self.tuning, entry.qp)

    # -- switching -----------------------------------------------------------------
    def select_formation(self, name: str) -> None:
        """Switch to the prebuilt model of formation ``name`` (the paper's switching signal).

        The torque estimate, previous input and plan carry over (the vehicle does not
        jump); only the prediction model changes. In LPV mode this sets the model used
        until arm angles are passed to :meth:`step`.

        Raises
        ------
        ValueError
            For an unknown formation (a wiring error, not a loop condition).
        """
        if name not in self._models:
            raise ValueError(f"unknown formation {name!r} (known: {', '.join(self._models)})")
        if self._active is not self._models[name]:
            self.formation_switches += 1
        self._active = self._models[name]

    def _schedule(self, arm_angles_rad: np.ndarray) -> None:
        """LPV: replace the active model when the scheduled inertia moved beyond tolerance."""
        try:
            j = np.asarray(self._inertia_fn(arm_angles_rad), dtype=float)  # type: ignore[misc]
        except Exception:  # noqa: BLE001 — a bad airframe callback must not stop the loop
            self.lpv_rejects += 1
            return
        if j.shape != (3,) or not np.all(np.isfinite(j)) or np.any(j <= 0.0):
            self.lpv_rejects += 1
            return
        tol = self.tuning.lpv_inertia_rebuild_tolerance
        if np.max(np.abs(j - self._active.qp.inertia_kgm2) / self._active.qp.inertia_kgm2) <= tol:
            return
        for entry in self._models.values():
            if np.max(np.abs(j - entry.qp.inertia_kgm2) / entry.qp.inertia_kgm2) <= tol:
                self._active = entry
                self.formation_switches += 1
                return
        try:
            self._active = self._build("lpv", j)
        except Exception:  # noqa: BLE001 — keep flying on the previous model
            self.lpv_rejects += 1
            return
        self.model_rebuilds += 1

    # -- loop ------------------------------------------------------------------------
    def step(self, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
             reference_euler_rad: np.ndarray,
             arm_angles_rad: np.ndarray | None = None,
             torque_disturbance_nm: np.ndarray | None = None,
             input_offsets_nm: np.ndarray | None = None) -> AttitudeMpcOutput:
        """One MPC tick: build the gradient and bounds, solve, apply the first move.

        With ``torque_disturbance_nm`` (an external torque ``d``, body FRD, N·m, held over the
        horizon: :class:`~firmware_model.control.disturbance_observer.TorqueDisturbanceObserver`)
        the model is ``I d(deta)/dt = tau + d``. That is exactly the paper's model in the
        shifted torque ``tau~ = tau + d`` driven by ``u~ = u + d``: the same QP is solved from
        the torque state ``tau_est + d`` with the box and the first rate row shifted by ``d``
        (``|u| <= limit`` on the real input), and its steady-state input is ``u_ss = -d``
        (``R`` weighs ``u + d``). The real input is ``u~ - d``, the QP stays exact. None: the
        paper's model, the same arithmetic as before.

        Parameters
        ----------
        euler_rad : ndarray, shape (3,)
            Measured ``[phi, theta, psi]`` (ZYX, FRD body vs NED world), rad.
        euler_rates_rad_s : ndarray, shape (3,)
            Measured Euler-angle rates ``[dphi, dtheta, dpsi]``, rad/s.
        reference_euler_rad : ndarray, shape (3,)
            Attitude setpoint ``[phi*, theta*, psi*]``, rad (yaw error is wrapped).
        arm_angles_rad : ndarray, shape (4,), optional
            Measured servo angles, rad; used only with ``model_mode: lpv`` (the scheduled model).
        input_offsets_nm : ndarray, shape (Np, 3), optional
            A known offset ``v_k`` of the torque input over the horizon, N·m: the model is
            ``tau_{k+1} = a tau_k + (1 - a)(u_k + v_k)`` (the morphing preview's torque that the
            motors' lag leaves out of a thrust redistribution,
            :mod:`firmware_model.control.morph_preview`). Predicted through
            :func:`input_offset_maps` (same QP, another gradient); ``v_0`` also moves the torque
            estimate. None: the paper's model, the same arithmetic as before.

        Returns
        -------
        AttitudeMpcOutput
            Finite torque within the limits, never raises for bad numbers or solver
            failures (see the module docstring).
        """
        t0 = self._clock()
        if self._lpv and arm_angles_rad is not None:
            arms = np.asarray(arm_angles_rad, dtype=float)
            if arms.shape == (4,) and all_finite(arms):
                self._schedule(arms)
            else:
                self.lpv_rejects += 1
        z = self._z
        try:
            # len() rejects scalars (which slice assignment would broadcast); a wrong
            # length or a non-numeric entry raises in the assignment.
            if len(euler_rad) != 3 or len(euler_rates_rad_s) != 3 \
                    or len(reference_euler_rad) != 3:
                return self._fallback("bad_input_shape", t0, None)
            z[0:3] = euler_rad
            z[3:6] = euler_rates_rad_s
            z[9:12] = reference_euler_rad
        except (ValueError, TypeError):
            return self._fallback("bad_input", t0, None)
        # z.z is finite only if every entry is (NaN/inf propagate; |z| > 1e154 also fails,
        # which is garbage anyway): one BLAS call instead of isfinite + all.
        if not math.isfinite(z.dot(z)):
            return self._fallback("non_finite_input", t0, None)
        dist = None
        if torque_disturbance_nm is not None:
            d = np.asarray(torque_disturbance_nm, dtype=float)
            if d.shape == (3,) and math.isfinite(d.dot(d)):
                dist = d
        nv = self._nv
        if dist is not None:
            z[6:9] = self._torque_est + dist
            # the same values as tile(-limit + d) / tile(limit + d), without three temporaries
            self._dist_rows[:] = dist
            np.add(self._plan_lower, self._dist_tiled, out=self._lower_box)
            np.add(self._plan_upper, self._dist_tiled, out=self._upper_box)
            self._box_shifted = True
        else:
            z[6:9] = self._torque_est
            if self._box_shifted:
                self._lower[:nv] = np.tile(-self._limit, self.tuning.control_horizon_steps)
                self._upper[:nv] = np.tile(self._limit, self.tuning.control_horizon_steps)
                self._box_shifted = False
        # Wrap the yaw error: solve towards psi + wrap(psi* - psi).
        psi = float(z[2])
        z[11] = psi + (float(z[11]) - psi + math.pi) % (2.0 * math.pi) - math.pi
        entry = self._active
        f = np.dot(entry.qp.gradient_map, z, out=self._last_gradient)
        offsets = None
        if input_offsets_nm is not None:
            v = np.asarray(input_offsets_nm, dtype=float)
            if v.shape == (self.tuning.prediction_horizon_steps, N_INPUTS) and math.isfinite(v.sum()):
                offsets = v.reshape(-1)
                if entry.offset_map is None:
                    entry.offset_map, entry.offset_bound_map = input_offset_maps(self.tuning, entry.qp)
                f += entry.offset_map @ offsets
            else:
                self.offset_rejects += 1
        # The first move's rate limit is measured against the input applied last tick
        # (views into the stacked bound vectors, written in place).
        u_prev = self._u_prev if dist is None else self._u_prev + dist
        np.subtract(u_prev, self._rate, out=self._lower_first_rate)
        np.add(u_prev, self._rate, out=self._upper_first_rate)
        if self._n_sb:
            shift = entry.qp.state_bound_map @ z[:N_STATES]
            if offsets is not None:
                shift = shift + entry.offset_bound_map @ offsets
            np.subtract(self._sb_lo, shift, out=self._lower_state_rows)
            np.subtract(self._sb_hi, shift, out=self._upper_state_rows)
        try:
            res = entry.backend.solve(f, self._lower, self._upper)
        except Exception as exc:  # noqa: BLE001 — the loop must never raise on a solver bug
            res = QpResult(None, False, f"exception:{type(exc).__name__}")
        self.solves += 1
        if not res.optimal:
            self.failures += 1
            return self._fallback(f"solver:{res.status}", t0, res.iterations,
                                  None if offsets is None else offsets[:N_INPUTS])
        sol = res.solution
        if sol is None or sol.shape != self._sol_shape or not math.isfinite(sol.dot(sol)):
            self.failures += 1
            return self._fallback("non_finite_solution", t0, res.iterations,
                                  None if offsets is None else offsets[:N_INPUTS])
        # The solver meets the box to its tolerance; clip so it holds exactly.
        if dist is not None:
            sol = sol - self._dist_tiled   # back to the real input
        plan = np.minimum(np.maximum(sol, self._plan_lower), self._plan_upper)
        plan = plan.reshape(-1, N_INPUTS)
        self._plan = plan
        self._plan_age = 0
        return self._emit(plan[0], "optimal", t0, False, res.iterations,
                          None if offsets is None else offsets[:N_INPUTS])

    # -- helpers -------------------------------------------------------------------
    def _fallback(self, status: str, t0: float, iterations: int | None,
                  offset: np.ndarray | None = None) -> AttitudeMpcOutput:
        self.fallbacks += 1
        if self._plan is not None and self._plan_age + 1 < self._plan.shape[0]:
            self._plan_age += 1
            u = self._plan[self._plan_age]
        else:
            self._plan = None
            u = np.zeros(N_INPUTS)   # zero torque, reached at the rate limit by _emit
        return self._emit(u, status, t0, True, iterations, offset)

    def _emit(self, u: np.ndarray, status: str, t0: float, fallback: bool,
              iterations: int | None, offset: np.ndarray | None = None) -> AttitudeMpcOutput:
        # Three scalars: plain floats are cheaper than six small numpy calls.
        up = self._u_prev.tolist()
        cmd = u.tolist()
        rate, lim = self._rate_list, self._limit_list
        a = self._torque_decay
        est = self._torque_est.tolist()
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            # Enforce rate then box exactly (u_prev is inside the box, so both hold after
            # this); for an optimal solution this only removes solver round-off.
            v = min(max(cmd[i], up[i] - rate[i]), up[i] + rate[i])
            v = min(max(v, -lim[i]), lim[i])
            out[i] = v
            # Propagate the torque estimate through the exact ZOH lag with the input.
            est[i] = a * est[i] + (1.0 - a) * v
        if offset is not None:      # the morphing preview's input offset v_0 acts on the torque too
            for i in range(3):
                est[i] += (1.0 - a) * float(offset[i])
        u = np.array(out)
        self._u_prev = u
        self._torque_est = np.array(est)
        dt = self._clock() - t0
        self._times[self._n_times % self._times.size] = dt
        self._n_times += 1
        return AttitudeMpcOutput(u.copy(), status, dt, fallback, iterations)
