"""DAQP's buffer ownership, settled: what the one DAQP wrapper (qp_backends.DaqpBackend) may assume.

The position MPC used to hand DAQP views of its arrays without keeping them, the attitude MPC
private copies kept alive "because DAQP may keep pointers". These tests pin down what DAQP
0.11 actually does, so the single wrapper rests on measured behaviour:

* ``Model.setup`` holds its own references to the arrays it was given (their reference
  counts rise), so they cannot be freed under it;
* it solves with data copied at ``setup``/``update``: overwriting the caller's arrays after
  either call changes nothing, and neither does freeing them and reusing the memory.
"""

from __future__ import annotations

import gc
import sys

import daqp
import numpy as np
import pytest

from firmware_model.control.qp_backends import DaqpBackend, QpProblem, exact_qp_solution


def _problem(seed: int = 3, n: int = 6, m: int = 4):
    """A random strictly convex QP with active simple bounds and general rows."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    h = a @ a.T + n * np.eye(n)
    c = rng.normal(size=(m, n))
    f = 10.0 * rng.normal(size=n)          # large gradient: several bounds active
    lower = np.concatenate([-np.ones(n), -0.5 * np.ones(m)])
    upper = np.concatenate([np.ones(n), 0.5 * np.ones(m)])
    return h, f, c, lower, upper


def _exact(h, f, c, lower, upper) -> np.ndarray:
    ref = exact_qp_solution(QpProblem(h, f, c, lower, upper))
    assert ref.certified
    return ref.solution


def test_daqp_holds_references_to_the_setup_arrays():
    h, f, c, lower, upper = _problem()
    sense = np.zeros(lower.shape[0], dtype=np.int32)
    arrays = (h, np.zeros_like(f), c, upper, lower, sense)
    before = [sys.getrefcount(x) for x in arrays]
    model = daqp.Model()
    flag, _ = model.setup(*arrays)
    assert flag >= 0
    after = [sys.getrefcount(x) for x in arrays]
    assert all(a > b for a, b in zip(after, before)), (before, after)
    del model
    gc.collect()
    assert [sys.getrefcount(x) for x in arrays] == before     # released with the workspace


def test_daqp_solves_with_its_own_copy_of_setup_and_update_data():
    # GIVEN a DAQP model set up and updated from caller arrays
    h, f, c, lower, upper = _problem()
    x_ref = _exact(h, f, c, lower, upper)
    hh, cc, lo, hi = h.copy(), c.copy(), lower.copy(), upper.copy()
    model = daqp.Model()
    model.setup(hh, np.zeros_like(f), cc, hi, lo, np.zeros(lower.shape[0], dtype=np.int32))
    ff = f.copy()
    model.update(f=ff, bupper=hi, blower=lo)
    # WHEN every array the caller passed is overwritten
    hh[:] = 7.0 * np.eye(hh.shape[0])
    cc[:] = 0.0
    lo[:] = -100.0
    hi[:] = 100.0
    ff[:] = 0.0
    x, _, flag, _ = model.solve()
    # THEN the solution is that of the problem as given (1e-9: DAQP's exact active set,
    # round-off of the factorisation of a condition-number ~10 Hessian)
    assert flag == 1
    np.testing.assert_allclose(x, x_ref, atol=1e-9)


def test_backend_survives_the_callers_arrays_being_freed_and_reused():
    h, f, c, lower, upper = _problem(seed=11)
    x_ref = _exact(h, f, c, lower, upper)
    be = DaqpBackend()
    arrays = [h.copy(), c.copy(), lower.copy(), upper.copy()]
    be.setup(*arrays)
    del arrays
    gc.collect()
    junk = [np.full(64, 1e300) for _ in range(20000)]     # reuse the freed memory
    res = be.solve(f, lower, upper)
    assert res.optimal and res.status == "optimal"
    np.testing.assert_allclose(res.solution, x_ref, atol=1e-9)
    del junk


@pytest.mark.parametrize("read_only", [False, True])
def test_backend_accepts_read_only_and_non_contiguous_input(read_only):
    # the wrapper copies into the C-ordered float64 buffers DAQP's interface needs
    h, f, c, lower, upper = _problem(seed=5)
    x_ref = _exact(h, f, c, lower, upper)
    ht = np.asfortranarray(h)
    ct = np.asfortranarray(c)
    if read_only:
        for a in (ht, ct, lower, upper):
            a.setflags(write=False)
    be = DaqpBackend()
    be.setup(ht, ct, lower, upper)
    res = be.solve(f, lower.copy(), upper.copy())
    assert res.optimal
    np.testing.assert_allclose(res.solution, x_ref, atol=1e-9)


def test_unset_backend_reports_instead_of_raising():
    res = DaqpBackend().solve(np.zeros(2), -np.ones(2), np.ones(2))
    assert not res.optimal and res.solution is None and res.status == "not_set_up"
