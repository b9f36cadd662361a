"""The build-time numerics give the results recorded in the golden file, and equal scipy's.

The controller's ``expm`` / ``solve_discrete_are`` are numpy-only
(``firmware_model/control/matrix_functions.py``: importing scipy.linalg cost the controller
process ~27 MB of peak RSS); here they are held to ``scipy.linalg`` on random and on the
shipped models, and every model to the golden file.

``tests/data/offline_numerics_golden.json`` holds what the removed Padé(13) matrix
exponential and the Riccati fixed-point iteration produced for the shipped tuning files
(recorded before they were removed). The discretised models and the terminal weight built
with ``scipy.linalg.expm`` / ``solve_discrete_are`` must equal them within the stated
tolerances; the airframe fit on ``scipy.optimize.least_squares`` is held to the shipped
parameters by ``tests/test_airframe_config.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from foldquad_core.constants import GRAVITY_M_S2
from firmware_model.control.attitude_mpc import (PAPER_FORMATION_INERTIAS_KGM2, discretise_attitude_model,
                                                 load_attitude_mpc_tuning)
from firmware_model.control.position_mpc import build_condensed_qp, discretise_position_model, load_position_mpc_tuning
from firmware_model.control.reference_smoother import ReferenceSmoother

GOLDEN = json.loads((Path(__file__).parent / "data" / "offline_numerics_golden.json").read_text())

#: Two double-precision exponentials of the same matrix (norm < 1, no squaring needed for
#: these step sizes) differ by round-off: 1e-13 of the largest entry.
EXPM_ATOL_REL = 1e-13
#: The removed iteration stopped at a relative change of 1e-10 per step; its error is a
#: small multiple of that (the closed loop contracts by ~0.9 per step), scipy's DARE solver
#: is accurate to round-off: 1e-8 relative to the largest entry covers the gap.
RICCATI_RTOL = 1e-8


def _close(actual, expected, rel):
    expected = np.asarray(expected)
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rel * max(1.0, np.abs(expected).max()))


def test_position_model_discretisation_and_terminal_weight():
    tun = load_position_mpc_tuning()
    a, b, d = discretise_position_model(tun, GRAVITY_M_S2)
    g = GOLDEN["position"]
    _close(a, g["a"], EXPM_ATOL_REL)
    _close(b, g["b"], EXPM_ATOL_REL)
    _close(d, g["d"], EXPM_ATOL_REL)
    p = build_condensed_qp(tun, GRAVITY_M_S2).terminal_weight
    _close(p, g["riccati_p"], RICCATI_RTOL)
    np.testing.assert_array_equal(p, p.T)      # symmetric exactly: the Hessian built on it is


@pytest.mark.parametrize("formation", sorted(PAPER_FORMATION_INERTIAS_KGM2))
def test_attitude_model_discretisation(formation):
    tun = load_attitude_mpc_tuning()
    a, b = discretise_attitude_model(PAPER_FORMATION_INERTIAS_KGM2[formation], tun.torque_time_constant_s,
                                     tun.sample_time_s)
    _close(a, GOLDEN["attitude"][formation]["a"], EXPM_ATOL_REL)
    _close(b, GOLDEN["attitude"][formation]["b"], EXPM_ATOL_REL)


def test_reference_smoother_coefficients():
    sm = ReferenceSmoother(0.5, load_position_mpc_tuning().sample_time_s)
    g = GOLDEN["smoother_0.5s"]
    _close(sm._a, g["a"], EXPM_ATOL_REL)
    _close(sm._b0, g["b0"], EXPM_ATOL_REL)
    _close(sm._b1, g["b1"], EXPM_ATOL_REL)


# -- matrix_functions (numpy) against scipy.linalg ------------------------------------------
#: The same Padé(13) algorithm as scipy's; round-off of the matrix products and the solve
#: grows with the squarings: 1e-13 of the largest entry covers norms up to ~50 (6 squarings).
EXPM_VS_SCIPY_REL = 1e-13
#: Doubling against scipy's Schur-vector method: both at round-off of a conditioned problem;
#: 1e-10 of the largest entry (measured ~1e-13 on the position model).
DARE_VS_SCIPY_REL = 1e-10


@pytest.mark.parametrize("n, scale", [(1, 0.5), (3, 0.1), (6, 2.0), (9, 8.0), (16, 1.0), (12, 40.0)])
def test_numpy_expm_equals_scipy(n, scale):
    import scipy.linalg

    from firmware_model.control.matrix_functions import expm
    m = np.random.default_rng(n).normal(size=(n, n)) * scale
    _close(expm(m), scipy.linalg.expm(m), EXPM_VS_SCIPY_REL)


def test_numpy_dare_equals_scipy_on_the_position_model_and_random_systems():
    import scipy.linalg

    from firmware_model.control.matrix_functions import solve_discrete_are
    tun = load_position_mpc_tuning()
    a, b, _ = discretise_position_model(tun, GRAVITY_M_S2)
    cases = [(a, b, np.diag(tun.state_weights), np.diag(tun.input_weights))]
    rng = np.random.default_rng(3)
    for n, m in ((2, 1), (4, 2), (6, 3)):
        a_r = rng.normal(size=(n, n)) * 0.6          # some unstable modes: the DARE still has a solution
        b_r = rng.normal(size=(n, m))
        c = rng.normal(size=(n, n))
        cases.append((a_r, b_r, c @ c.T + 0.1 * np.eye(n), np.eye(m)))
    for a_c, b_c, q_c, r_c in cases:
        x = solve_discrete_are(a_c, b_c, q_c, r_c)
        _close(x, scipy.linalg.solve_discrete_are(a_c, b_c, q_c, r_c), DARE_VS_SCIPY_REL)


def test_numpy_matrix_functions_reject_bad_input():
    from firmware_model.control.matrix_functions import expm, solve_discrete_are
    with pytest.raises(ValueError, match="square"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        expm(np.array([[np.nan]]))
    with pytest.raises(ValueError, match="shapes"):
        solve_discrete_are(np.eye(2), np.ones((3, 1)), np.eye(2), np.eye(1))
    # (A, B) not stabilisable: an unstable mode B cannot reach
    with pytest.raises(ValueError, match="did not converge"):
        solve_discrete_are(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1))
