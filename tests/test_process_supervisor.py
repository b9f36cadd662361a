"""Process supervisor: success, failure, death, hangs, signals to the parent, no orphans.

Children are small ``python -c`` programs. "Gone" is checked in /proc: a pid that is
missing, or a zombie whose parent (init in a container) has not reaped it yet, no longer
runs.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from foldquad.run.supervisor import (Supervisor, TerminationRequested, find_free_instance,
                                         port_is_free)

PY = sys.executable


def running(pid: int) -> bool:
    """True if ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    state = stat.rsplit(")", 1)[1].split()[0]
    return state not in ("Z", "X")


def wait_gone(pid: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not running(pid):
            return True
        time.sleep(0.02)
    return not running(pid)


def wait_file(path: Path, timeout_s: float = 5.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().strip():
            return path.read_text().strip()
        time.sleep(0.02)
    raise AssertionError(f"{path} was not written within {timeout_s} s")


def py(code: str) -> list[str]:
    return [PY, "-c", textwrap.dedent(code)]


SLEEP_FOREVER = py("import time\nprint('up', flush=True)\ntime.sleep(60)")


# ======================================================================================
# Normal end and failures
# ======================================================================================
def test_both_children_succeed_and_log_to_run_dir(tmp_path):
    with Supervisor(tmp_path / "run") as sup:
        sup.start("sitl", py("print('sitl done')"))
        sup.start("fc", py("import sys; print('fc done'); print('to stderr', file=sys.stderr)"))
        outcome = sup.run(timeout_s=10)
    assert outcome.ok, outcome.message
    assert sorted(e.name for e in outcome.exits) == ["fc", "sitl"]
    assert all(e.returncode == 0 and e.reason == "exited normally (code 0)" for e in outcome.exits)
    assert (tmp_path / "run" / "sitl.log").read_text() == "sitl done\n"
    fc_log = (tmp_path / "run" / "fc.log").read_text()
    assert "fc done" in fc_log and "to stderr" in fc_log


def test_failure_of_one_child_is_reported_within_2_s_and_stops_the_other(tmp_path):
    with Supervisor(tmp_path) as sup:
        sitl_pid = sup.start("sitl", SLEEP_FOREVER)
        sup.start("fc", py("""
            import sys, time
            time.sleep(0.3)
            print('solver diverged: boom', flush=True)
            sys.exit(3)"""))
        t0 = time.monotonic()
        outcome = sup.run(timeout_s=20)
        elapsed = time.monotonic() - t0
    assert not outcome.ok
    assert outcome.failed is not None and outcome.failed.name == "fc"
    assert outcome.failed.returncode == 3 and outcome.failed.reason == "exited with code 3"
    assert "boom" in outcome.failed.log_tail
    assert "fc" in outcome.message and "exited with code 3" in outcome.message and "sitl" in outcome.message
    # 0.3 s of child run time plus a SIGTERM'd sleeper: far below 0.3 + 2 s
    assert elapsed < 2.3, elapsed
    sitl_exit = next(e for e in outcome.exits if e.name == "sitl")
    assert sitl_exit.reason == "stopped by the supervisor (SIGTERM)" and sitl_exit.stopped_by_supervisor
    assert not running(sitl_pid)
    assert "fc (pid" in outcome.failed.describe() and "boom" in outcome.failed.describe()


def test_death_by_signal_is_named(tmp_path):
    with Supervisor(tmp_path) as sup:
        sup.start("sitl", SLEEP_FOREVER)
        sup.start("fc", py("import os, signal; os.kill(os.getpid(), signal.SIGSEGV)"))
        outcome = sup.run(timeout_s=10)
    assert outcome.failed.name == "fc"
    assert outcome.failed.returncode == -signal.SIGSEGV
    assert outcome.failed.reason == "killed by SIGSEGV"


def test_child_ignoring_sigterm_is_killed_after_grace(tmp_path):
    sup = Supervisor(tmp_path)
    pid = sup.start("stubborn", py("""
        import signal, time
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print('ignoring', flush=True)
        time.sleep(60)"""))
    wait_file(tmp_path / "stubborn.log")  # SIG_IGN is in place
    t0 = time.monotonic()
    (ex,) = sup.stop_all(grace_s=0.3)
    elapsed = time.monotonic() - t0
    assert ex.reason == "killed by the supervisor (SIGKILL) after ignoring SIGTERM"
    assert ex.returncode == -signal.SIGKILL
    assert 0.3 <= elapsed < 2.0, elapsed
    assert not running(pid)
    assert sup.stop_all() == []  # idempotent


def test_overall_timeout_stops_everything(tmp_path):
    with Supervisor(tmp_path) as sup:
        a = sup.start("sitl", SLEEP_FOREVER)
        b = sup.start("fc", SLEEP_FOREVER)
        outcome = sup.run(timeout_s=0.3)
    assert not outcome.ok and outcome.failed is None
    assert "timeout after 0.3 s" in outcome.message
    assert not running(a) and not running(b)


def test_child_that_outstays_linger_after_the_other_finished_fails_the_run(tmp_path):
    with Supervisor(tmp_path) as sup:
        sup.start("sitl", py("print('scenario finished')"))
        fc = sup.start("fc", SLEEP_FOREVER)
        outcome = sup.run(timeout_s=10, linger_s=0.3)
    assert not outcome.ok
    assert "sitl finished but fc did not exit within 0.3 s" in outcome.message
    assert not running(fc)


def test_wait_any_times_out_then_reports_each_exit_once(tmp_path):
    sup = Supervisor(tmp_path)
    sup.start("slow", py("import time; time.sleep(0.4)"))
    t0 = time.monotonic()
    assert sup.wait_any(0.1) is None
    assert 0.08 <= time.monotonic() - t0 < 0.4  # no early return, no hang
    ex = sup.wait_any(5.0)
    assert ex is not None and ex.name == "slow" and ex.ok
    assert sup.wait_any(0.1) is None


def test_start_errors(tmp_path):
    sup = Supervisor(tmp_path)
    with pytest.raises(OSError, match="cannot start fc"):
        sup.start("fc", [str(tmp_path / "no-such-program")])
    sup.start("sitl", py("pass"))
    with pytest.raises(ValueError, match="already started"):
        sup.start("sitl", py("pass"))
    with pytest.raises(ValueError, match="plain file name"):
        sup.start("../x", py("pass"))
    sup.stop_all()


# ======================================================================================
# No orphans
# ======================================================================================
GRANDCHILD = """
    import subprocess, sys, time
    g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    open(sys.argv[1], 'w').write(str(g.pid))
    {after}
"""


def test_grandchild_left_by_an_exiting_child_is_killed(tmp_path):
    pidfile = tmp_path / "grandchild.pid"
    sup = Supervisor(tmp_path)
    sup.start("fc", py(GRANDCHILD.format(after="")) + [str(pidfile)])
    ex = sup.wait_any(10.0)
    assert ex is not None and ex.ok
    assert wait_gone(int(wait_file(pidfile)), 2.0)


def test_stop_all_kills_the_whole_process_group(tmp_path):
    pidfile = tmp_path / "grandchild.pid"
    sup = Supervisor(tmp_path)
    child = sup.start("sitl", py(GRANDCHILD.format(after="time.sleep(60)")) + [str(pidfile)])
    grandchild = int(wait_file(pidfile))
    sup.stop_all(grace_s=1.0)
    assert not running(child)
    assert wait_gone(grandchild, 2.0)


PARENT = """
    import sys, time
    from foldquad.run.supervisor import Supervisor, TerminationRequested
    run_dir = sys.argv[1]
    try:
        with Supervisor(run_dir) as sup:
            pid = sup.start("sitl", [sys.executable, "-c", '''
    import signal, sys, time
    def bye(signum, frame):
        print("sitl got SIGTERM", flush=True)
        sys.exit(0)
    signal.signal(signal.SIGTERM, bye)
    print("sitl up", flush=True)
    time.sleep(60)
    '''])
            open(run_dir + "/child.pid", "w").write(str(pid))
            sup.run()
    except TerminationRequested as exc:
        sys.exit(128 + exc.signum)
    except KeyboardInterrupt:
        sys.exit(130)
"""


def start_parent(tmp_path: Path) -> tuple[subprocess.Popen, int]:
    parent = subprocess.Popen([PY, "-c", textwrap.dedent(PARENT), str(tmp_path)])
    child = int(wait_file(tmp_path / "child.pid"))
    wait_file(tmp_path / "sitl.log")  # the child's SIGTERM handler is installed
    return parent, child


def test_parent_killed_with_sigkill_takes_the_child_along(tmp_path):
    parent, child = start_parent(tmp_path)
    assert running(child)
    parent.kill()
    parent.wait(5)
    assert wait_gone(child, 2.0)  # PR_SET_PDEATHSIG


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, 130)])
def test_sigterm_or_ctrl_c_to_parent_stops_children_gracefully(tmp_path, sig, code):
    parent, child = start_parent(tmp_path)
    parent.send_signal(sig)
    assert parent.wait(5) == code
    assert not running(child)
    # the child was stopped by the supervisor's SIGTERM, not by the death signal
    assert "sitl got SIGTERM" in (tmp_path / "sitl.log").read_text()


def test_termination_requested_is_a_keyboard_interrupt():
    exc = TerminationRequested(signal.SIGTERM)
    assert isinstance(exc, KeyboardInterrupt) and exc.signum == signal.SIGTERM
    assert "SIGTERM" in str(exc)


# ======================================================================================
# Instance ports
# ======================================================================================
def free_base_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1] - 10  # room below and above in the ephemeral range


def test_find_free_instance_skips_instances_with_busy_tcp_port():
    base = free_base_port()
    busy = []
    for n in (0, 1):
        s = socket.socket()
        s.bind(("127.0.0.1", base + n))
        s.listen(1)
        busy.append(s)
    try:
        assert not port_is_free("127.0.0.1", base)
        assert find_free_instance("127.0.0.1", tcp_base_ports=(base,), udp_base_ports=()) == 2
    finally:
        for s in busy:
            s.close()


def test_find_free_instance_checks_udp_ports_too():
    tcp_base, udp_base = free_base_port(), free_base_port() + 5
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    u.bind(("127.0.0.1", udp_base))
    try:
        assert find_free_instance("127.0.0.1", tcp_base_ports=(tcp_base,), udp_base_ports=(udp_base,)) >= 1
        with pytest.raises(RuntimeError, match="no free instance"):
            find_free_instance("127.0.0.1", tcp_base_ports=(tcp_base,), udp_base_ports=(udp_base,),
                               max_instances=1)
    finally:
        u.close()


def test_an_instance_handed_out_is_leased_so_concurrent_callers_get_different_ones():
    # the race that failed `foldquad run` under parallel load: two callers check at the same
    # moment, both see instance N free, the second SITL cannot bind. Leased instances are
    # skipped for lease_s; with lease_s=0 the old behaviour (same answer twice) comes back.
    from concurrent.futures import ThreadPoolExecutor
    tcp_base, udp_base = free_base_port(), free_base_port() + 5
    kw = {"tcp_base_ports": (tcp_base,), "udp_base_ports": (udp_base,), "max_instances": 8}
    a = find_free_instance("127.0.0.1", **kw)
    b = find_free_instance("127.0.0.1", **kw)
    assert a != b
    with ThreadPoolExecutor(4) as ex:
        got = list(ex.map(lambda _: find_free_instance("127.0.0.1", **kw), range(4)))
    assert len(set(got) | {a, b}) == 6          # six callers, six instances, nothing bound
    with pytest.raises(RuntimeError, match="no free instance"):
        for _ in range(3):                       # 8 instances: 6 leased, 2 left
            find_free_instance("127.0.0.1", **kw)
    tcp2, udp2 = free_base_port(), free_base_port() + 5
    kw0 = {"tcp_base_ports": (tcp2,), "udp_base_ports": (udp2,), "lease_s": 0.0}
    assert find_free_instance("127.0.0.1", **kw0) == find_free_instance("127.0.0.1", **kw0)


def test_a_child_killed_by_someone_else_while_the_stop_begins_is_not_a_supervisor_stop(tmp_path):
    """The kill -9 race of a lockstep run: the controller is SIGKILLed from outside; its socket
    closes before it is a zombie, its peer exits first and the supervisor starts stopping the
    rest while the killed one is still being torn down. Its SIGTERM flag is then set, but it died
    of a SIGKILL the supervisor never sent: its exit is its own (not stopped_by_supervisor)."""
    sup = Supervisor(tmp_path)
    pid = sup.start("fc", SLEEP_FOREVER)
    child = sup._children["fc"]
    child.term_sent = True            # the stop's SIGTERM flag, as when it was not yet a zombie
    os.kill(pid, signal.SIGKILL)      # ... but the death is someone else's SIGKILL
    (ex,) = sup.stop_all(grace_s=2.0)
    assert ex.returncode == -signal.SIGKILL
    assert ex.reason == "killed by SIGKILL" and not ex.stopped_by_supervisor
