"""--nice of the real-time processes (foldquad_core/process_priority.py)."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import pytest

from foldquad_core import process_priority
from foldquad_core.process_priority import check_nice, set_niceness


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
