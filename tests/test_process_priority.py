"""--nice, --rt-priority and the BLAS thread limit of the real-time processes (foldquad_core/process_priority.py)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import pytest

from foldquad_core import process_priority
from foldquad_core.process_priority import check_nice, check_rt_priority, set_niceness, set_realtime_priority


def test_niceness_is_checked_with_the_value_named():
    assert check_nice("-10") == -10 and check_nice("19") == 19
    for bad in ("20", "-21", "x", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad) if not bad.lstrip("-").isdigit() else bad):
            check_nice(bad)


def test_set_niceness_takes_effect_in_a_fresh_process():
    # raising niceness (lowering priority) needs no privilege: it must take effect, for the
    # process and the threads it starts afterwards (Linux niceness is per thread, inherited)
    code = ("import os, threading; from foldquad_core.process_priority import set_niceness; "
            "r = set_niceness(os.getpriority(os.PRIO_PROCESS, 0) + 3); out = []; "
            "t = threading.Thread(target=lambda: out.append(os.getpriority(os.PRIO_PROCESS, 0))); t.start(); t.join(); "
            "print(r, os.getpriority(os.PRIO_PROCESS, 0), out[0])")
    base = os.getpriority(os.PRIO_PROCESS, 0)
    got = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert got == ["None", str(base + 3), str(base + 3)]


def test_without_permission_it_says_so_and_runs_on(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(process_priority.os, "setpriority", refuse)
    msg = set_niceness(-10)
    assert msg is not None and "CAP_SYS_NICE" in msg and "-10" in msg


@pytest.mark.parametrize("prog", ["foldquad_sitl.sitl_process", "firmware_model.fc_process"])
def test_a_bad_nice_is_a_usage_error_naming_it(prog):
    r = subprocess.run([sys.executable, "-m", prog, "--nice", "40"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--nice" in r.stderr and "40" in r.stderr


def test_rt_priority_is_checked_with_the_value_named():
    assert check_rt_priority("1") == 1 and check_rt_priority("99") == 99
    for bad in ("0", "100", "x", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError, match=repr(bad) if not bad.isdigit() else bad):
            check_rt_priority(bad)


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no SCHED_FIFO on this OS")
def test_rt_priority_takes_effect_or_says_why_not_in_a_fresh_process():
    # in a child: a SCHED_FIFO pytest would starve the machine's other tasks. Where the
    # permission is there (root, CAP_SYS_NICE, an RLIMIT_RTPRIO >= 7) the thread is under
    # SCHED_FIFO at 7 and the summary says so; where it is not, one line says why and the
    # process stays under its normal policy
    code = ("import os, json; from foldquad_core.process_priority import set_realtime_priority, "
            "scheduling_in_force, realtime_priority_in_force; r = set_realtime_priority(7); "
            "print(json.dumps([r, realtime_priority_in_force(), scheduling_in_force()]))")
    r, in_force, sched = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                   check=True).stdout)
    if r is None:
        assert in_force and sched["policy"] == "fifo" and sched["rt_priority"] == 7
    else:
        assert "real-time priority 7" in r and not in_force and sched["rt_priority"] == 0


def test_rt_priority_without_permission_says_so(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(process_priority.os, "sched_setscheduler", refuse, raising=False)
    msg = set_realtime_priority(50)
    assert msg is not None and "CAP_SYS_NICE" in msg and "50" in msg and "normal priority" in msg


def test_blas_is_limited_to_one_thread_in_a_fresh_process():
    # numpy's and scipy's OpenBLAS both loaded, limited at run time; a library loaded later
    # reads the environment the call set
    code = ("import json, numpy, scipy.linalg; from foldquad_core.process_priority import limit_blas_threads; "
            "from threadpoolctl import threadpool_info; n = limit_blas_threads(1); "
            "print(json.dumps([n, [l['num_threads'] for l in threadpool_info() if l['user_api'] == 'blas'], "
            "__import__('os').environ['OPENBLAS_NUM_THREADS']]))")
    n, threads, env = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                                check=True).stdout)
    assert n == len(threads) >= 1 and set(threads) == {1} and env == "1"


def _blas_threads_at_load(module: str) -> list[int]:
    # a fresh process asked for two BLAS threads (as on a 2-core machine by default) imports
    # ``module`` and reports its BLAS pools' sizes, before anything limits them at run time
    code = (f"import json, {module}, numpy, threadpoolctl; "
            "print(json.dumps([l['num_threads'] for l in threadpoolctl.threadpool_info() if l['user_api'] == 'blas']))")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="2", OMP_NUM_THREADS="2")
    return json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                                     env=env, timeout=60).stdout)


@pytest.mark.parametrize("module", ["foldquad_sitl.sitl_process", "firmware_model.fc_process", "foldquad.cli"])
def test_the_entry_modules_load_blas_with_one_thread(module):
    # the control: numpy alone starts the pool asked for (2, or 1 on a machine of one core, where
    # OpenBLAS caps it); each entry module imports foldquad_core.one_blas_thread before numpy, so
    # numpy's OpenBLAS loads with one thread whatever the environment asked (issue 19: the pool's
    # start cost ~0.1 s of CPU per vehicle process)
    control = _blas_threads_at_load("json")
    assert control == [min(2, os.cpu_count() or 1)]
    assert _blas_threads_at_load(module) == [1]


@pytest.mark.parametrize("prog", ["foldquad_sitl.sitl_process", "firmware_model.fc_process"])
def test_a_bad_rt_priority_is_a_usage_error_naming_it(prog):
    r = subprocess.run([sys.executable, "-m", prog, "--rt-priority", "0"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--rt-priority" in r.stderr and "0" in r.stderr
