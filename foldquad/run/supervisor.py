"""Run the SITL and controller as separate OS processes and never leave one behind.

Used by ``foldquad run``: :meth:`Supervisor.start` launches each child in its own
process group with its output in ``<run_dir>/<name>.log``; :meth:`Supervisor.run` (or
:meth:`wait_any`) notices within milliseconds when either child exits and says which one
and why, with the tail of its log; :meth:`stop_all` (also called by ``with`` on any exit
path, Ctrl-C and SIGTERM included) terminates, waits, then kills each group.

Layers of "no orphans, ever":

1. each child leads its own process group, so its helpers are signalled with it
   (``killpg``), and a Ctrl-C in the terminal reaches only the parent, which then stops
   the children in order;
2. ``PR_SET_PDEATHSIG`` (Linux ``prctl``) makes the kernel SIGKILL a child when the
   parent dies, even by ``kill -9``;
3. when a child exits on its own, what is left of its group is SIGKILLed before the
   child is reaped (so its process-group id cannot have been reused).

Limits: PDEATHSIG fires when the *thread* that started the child exits, so call
:meth:`start` from the main thread (or one that outlives the supervisor); a grandchild
that leaves the group (``setsid``) and outlives its parent is not tracked.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_PR_SET_PDEATHSIG = 1
#: How much of a log is read for the tail shown in reports, bytes.
_TAIL_READ_BYTES = 16384
#: Poll period when pidfd_open is not available (Linux < 5.3), s.
_POLL_PERIOD_S = 0.02


class TerminationRequested(KeyboardInterrupt):
    """The supervising process got SIGTERM or SIGHUP (raised inside ``with Supervisor``).

    A KeyboardInterrupt subclass so that code which handles Ctrl-C handles this too.

    Attributes
    ----------
    signum : int
        The signal received.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(f"received {signal.Signals(signum).name}")
        self.signum = signum


@dataclass(frozen=True)
class ChildExit:
    """How one child ended.

    Attributes
    ----------
    name : str
        Name given to :meth:`Supervisor.start`.
    pid : int
        Its process id.
    returncode : int
        Exit code, or −signal number when killed by a signal.
    reason : str
        Human-readable: "exited with code 3", "killed by SIGSEGV", "stopped by the
        supervisor (SIGTERM)", "killed by the supervisor (SIGKILL) after ignoring SIGTERM".
    stopped_by_supervisor : bool
        True if :meth:`Supervisor.stop_all` ended it.
    log_path : Path
        Its combined stdout/stderr.
    log_tail : str
        The last lines of that log.
    """

    name: str
    pid: int
    returncode: int
    reason: str
    stopped_by_supervisor: bool
    log_path: Path
    log_tail: str

    @property
    def ok(self) -> bool:
        """Exited by itself with code 0."""
        return self.returncode == 0 and not self.stopped_by_supervisor

    def describe(self) -> str:
        """One report paragraph: who, why, log location and tail."""
        tail = "\n".join("    " + line for line in self.log_tail.splitlines()) or "    (log empty)"
        return f"{self.name} (pid {self.pid}) {self.reason}; log {self.log_path}, last lines:\n{tail}"


@dataclass(frozen=True)
class RunOutcome:
    """Result of :meth:`Supervisor.run`.

    Attributes
    ----------
    ok : bool
        Every child exited by itself with code 0.
    exits : tuple of ChildExit
        All children, in the order they ended.
    failed : ChildExit or None
        The child whose failure ended the run (None on success or timeout).
    message : str
        One-line summary naming the child and the reason.
    """

    ok: bool
    exits: tuple[ChildExit, ...]
    failed: ChildExit | None
    message: str


@dataclass
class _Child:
    name: str
    argv: tuple[str, ...]
    popen: subprocess.Popen
    log_path: Path
    pidfd: int | None
    term_sent: bool = False
    kill_sent: bool = False
    exit: ChildExit | None = None


def _load_prctl() -> Any:
    # Loaded in the parent: after fork only the call itself runs (no dlopen in the child).
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):  # not Linux
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


def _make_preexec(prctl: Any, parent_pid: int, death_signal: int) -> Any:
    def preexec() -> None:  # runs in the child between fork and exec
        if prctl is not None and prctl(_PR_SET_PDEATHSIG, death_signal, 0, 0, 0) != 0:
            os._exit(127)
        if os.getppid() != parent_pid:
            # the parent died before PDEATHSIG was armed: nobody would ever stop us
            os._exit(127)
    return preexec


def read_log_tail(path: Path, lines: int) -> str:
    """Last ``lines`` lines of a (possibly large, possibly binary) log file."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - _TAIL_READ_BYTES))
            data = f.read()
    except OSError:
        return ""
    text = data.decode("utf-8", errors="replace")
    return "\n".join(text.splitlines()[-lines:])


def _describe_returncode(rc: int) -> str:
    if rc == 0:
        return "exited normally (code 0)"
    if rc > 0:
        return f"exited with code {rc}"
    try:
        name = signal.Signals(-rc).name
    except ValueError:
        name = f"signal {-rc}"
    return f"killed by {name}"


class Supervisor:
    """Starts named child processes and stops them all, whatever happens.

    Parameters
    ----------
    run_dir : path
        Created if missing; each child logs to ``<run_dir>/<name>.log``.
    log_tail_lines : int
        Lines of log included in :class:`ChildExit`.
    death_signal : int
        Sent by the kernel to each child if this process dies (PR_SET_PDEATHSIG).
        SIGKILL by default: a child that ignored or hung on SIGTERM would be orphaned.
    """

    def __init__(self, run_dir: str | Path, *, log_tail_lines: int = 20,
                 death_signal: int = signal.SIGKILL) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.log_tail_lines = log_tail_lines
        self.death_signal = int(death_signal)
        self._children: dict[str, _Child] = {}
        self._order: list[ChildExit] = []   # every exit, in order
        self._queue: list[ChildExit] = []   # exits not yet returned by poll/wait_any
        self._prctl = _load_prctl()
        self._old_handlers: dict[int, Any] = {}
        self._stopping = False

    # -- starting --------------------------------------------------------------------
    def start(self, name: str, argv: Sequence[str], env: Mapping[str, str] | None = None,
              cwd: str | Path | None = None) -> int:
        """Start ``argv`` as child ``name``; return its pid.

        The child gets this process's environment updated with ``env`` and
        ``PYTHONUNBUFFERED=1`` (so its log is complete even if it is killed), stdin from
        /dev/null, stdout+stderr to ``<run_dir>/<name>.log``.

        Raises
        ------
        ValueError
            ``name`` already used or not a plain file name.
        OSError
            The program cannot be started (the message names it).
        """
        if name in self._children:
            raise ValueError(f"child {name!r} already started")
        if not name or "/" in name or name.startswith("."):
            raise ValueError(f"child name must be a plain file name, got {name!r}")
        child_env = dict(os.environ)
        child_env["PYTHONUNBUFFERED"] = "1"
        if env:
            child_env.update(env)
        log_path = self.run_dir / f"{name}.log"
        with open(log_path, "wb") as log:
            try:
                popen = subprocess.Popen(
                    list(argv), stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    env=child_env, cwd=None if cwd is None else str(cwd), close_fds=True,
                    process_group=0,
                    preexec_fn=_make_preexec(self._prctl, os.getpid(), self.death_signal))
            except OSError as exc:
                raise OSError(exc.errno, f"cannot start {name} ({argv[0]}): {exc.strerror}") from None
        pidfd: int | None
        try:
            pidfd = os.pidfd_open(popen.pid)
        except (AttributeError, OSError):
            pidfd = None
        self._children[name] = _Child(name, tuple(argv), popen, log_path, pidfd)
        return popen.pid

    # -- observing -------------------------------------------------------------------
    def pid(self, name: str) -> int:
        return self._children[name].popen.pid

    def running(self) -> list[str]:
        """Names of children not yet reaped."""
        return [c.name for c in self._children.values() if c.exit is None and not self._has_exited(c)]

    @property
    def exits(self) -> tuple[ChildExit, ...]:
        """Every child exit seen so far, in order."""
        return tuple(self._order)

    @staticmethod
    def _has_exited(child: _Child) -> bool:
        if child.exit is not None:
            return True
        try:
            # WNOWAIT: look without reaping, so the pid (and group id) stay ours
            info = os.waitid(os.P_PID, child.popen.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return True
        return info is not None

    def _reap(self, child: _Child) -> ChildExit:
        if child.exit is not None:
            return child.exit
        pgid = child.popen.pid
        # the leader is a zombie now: its group id cannot be reused, so this is safe
        try:
            os.killpg(pgid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        rc = child.popen.wait()
        if child.pidfd is not None:
            os.close(child.pidfd)
            child.pidfd = None
        stopped = child.term_sent
        if child.kill_sent and rc == -signal.SIGKILL:
            reason = "killed by the supervisor (SIGKILL) after ignoring SIGTERM"
        elif child.term_sent and rc == -signal.SIGKILL:
            # a SIGKILL the supervisor did not send: the child was killed by someone else and was
            # still being torn down when the stop began (its sockets close before it is a zombie,
            # so its peer can exit and be reaped first); that death is its own, not a stop
            reason, stopped = _describe_returncode(rc), False
        elif child.term_sent and rc == -signal.SIGTERM:
            reason = "stopped by the supervisor (SIGTERM)"
        elif child.term_sent:
            reason = f"stopped by the supervisor ({_describe_returncode(rc)})"
        else:
            reason = _describe_returncode(rc)
        child.exit = ChildExit(child.name, child.popen.pid, rc, reason, stopped,
                               child.log_path, read_log_tail(child.log_path, self.log_tail_lines))
        self._order.append(child.exit)
        return child.exit

    def _collect(self) -> None:
        for child in self._children.values():
            if child.exit is None and self._has_exited(child):
                self._queue.append(self._reap(child))

    def poll(self) -> list[ChildExit]:
        """Reap and return children that exited since the last report (no waiting)."""
        self._collect()
        out, self._queue = self._queue, []
        return out

    def wait_any(self, timeout_s: float | None) -> ChildExit | None:
        """Wait up to ``timeout_s`` (None = forever) for the next child exit.

        Returns within milliseconds of the exit (pidfd + select; 20 ms polling on
        kernels without pidfd), or None on timeout or when no child is left to report.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            self._collect()
            if self._queue:
                return self._queue.pop(0)
            live = [c for c in self._children.values() if c.exit is None]
            if not live:
                return None
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0.0:
                return None
            self._sleep_until_exit(live, remaining)

    @staticmethod
    def _sleep_until_exit(live: list[_Child], timeout_s: float | None) -> None:
        fds = [c.pidfd for c in live if c.pidfd is not None]
        if len(fds) == len(live):
            select.select(fds, [], [], timeout_s)  # a pidfd becomes readable at exit
        else:
            time.sleep(_POLL_PERIOD_S if timeout_s is None else min(_POLL_PERIOD_S, timeout_s))

    def signal(self, name: str, signum: int) -> bool:
        """Send ``signum`` to child ``name``'s process group, as a request (not a stop by the
        supervisor: the child's exit is judged by its code). False if it has exited already.

        Call from the thread that reaps (the one in :meth:`run`): the group id stays the
        child's until then.
        """
        child = self._children[name]
        if self._has_exited(child):
            return False
        try:
            os.killpg(child.popen.pid, signum)
        except (ProcessLookupError, PermissionError):
            return False
        return True

    # -- stopping --------------------------------------------------------------------
    def stop_all(self, grace_s: float = 2.0) -> list[ChildExit]:
        """SIGTERM every running child's group, wait ``grace_s``, SIGKILL what is left.

        Returns the exits of the children that were still running. Idempotent. While
        it runs, further SIGINT/SIGTERM are ignored so that a second Ctrl-C cannot
        interrupt the cleanup (main thread only).
        """
        restore = self._ignore_signals_during_stop()
        try:
            live = [c for c in self._children.values() if c.exit is None]
            for child in live:
                if not self._has_exited(child):
                    child.term_sent = True
                    try:
                        os.killpg(child.popen.pid, signal.SIGTERM)
                    except (ProcessLookupError, PermissionError):
                        pass
            deadline = time.monotonic() + max(0.0, grace_s)
            while True:
                waiting = [c for c in live if not self._has_exited(c)]
                remaining = deadline - time.monotonic()
                if not waiting or remaining <= 0.0:
                    break
                self._sleep_until_exit(waiting, remaining)
            for child in live:
                if not self._has_exited(child):
                    child.kill_sent = True
                    try:
                        os.killpg(child.popen.pid, signal.SIGKILL)
                    except (ProcessLookupError, PermissionError):
                        pass
            return [self._reap(child) for child in live]
        finally:
            restore()

    def run(self, timeout_s: float | None = None, *, linger_s: float = 5.0,
            grace_s: float = 2.0, poll=None, poll_interval_s: float = 0.05) -> RunOutcome:
        """Supervise until done: the policy of ``foldquad run``.

        * a child fails (non-zero code or signal) → stop the others at once, report it;
        * a child finishes with code 0 → the others get ``linger_s`` to finish too
          (e.g. the controller exits when the SITL closes the link), then are stopped
          and the run counts as failed;
        * ``timeout_s`` elapses → stop everything, failed.

        ``poll``, if given, is called (on this thread) about every ``poll_interval_s``
        while the children run: e.g. to :meth:`signal` one when a condition is met.
        """
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        first_ok: ChildExit | None = None
        first_ok_deadline = 0.0
        while True:
            if first_ok is not None:
                remaining = first_ok_deadline - time.monotonic()
                if deadline is not None:
                    remaining = min(remaining, deadline - time.monotonic())
            else:
                remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0.0:
                exit_ = None
            elif poll is not None:
                wait = poll_interval_s if remaining is None else min(remaining, poll_interval_s)
                exit_ = self.wait_any(wait)
                if exit_ is None and self.running() and (remaining is None or wait < remaining):
                    poll()
                    continue
            else:
                exit_ = self.wait_any(remaining)
            if exit_ is None and not self.running():
                # everyone has been reported
                exits = tuple(self._order)
                return RunOutcome(all(e.ok for e in exits), exits, None,
                                  "all children finished normally" if all(e.ok for e in exits)
                                  else "children failed")
            if exit_ is None:
                stopped = self.stop_all(grace_s)
                names = ", ".join(e.name for e in stopped)
                if first_ok is not None and (deadline is None or time.monotonic() < deadline):
                    msg = (f"{first_ok.name} finished but {names} did not exit within "
                           f"{linger_s} s; stopped")
                else:
                    msg = f"timeout after {timeout_s} s; stopped {names}"
                return RunOutcome(False, tuple(self._order), None, msg)
            if not exit_.ok:
                stopped = self.stop_all(grace_s)
                others = f"; stopped {', '.join(e.name for e in stopped)}" if stopped else ""
                return RunOutcome(False, tuple(self._order), exit_,
                                  f"{exit_.name} {exit_.reason}{others}")
            if first_ok is None:
                first_ok = exit_
                first_ok_deadline = time.monotonic() + linger_s

    # -- signals and context manager ----------------------------------------------
    def _raise_termination(self, signum: int, frame: Any) -> None:
        if self._stopping:
            return
        raise TerminationRequested(signum)

    def _ignore_signals_during_stop(self) -> Any:
        if threading.current_thread() is not threading.main_thread() or self._stopping:
            return lambda: None
        self._stopping = True
        saved = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}

        def restore() -> None:
            for s, h in saved.items():
                signal.signal(s, h)
            self._stopping = False
        return restore

    def __enter__(self) -> "Supervisor":
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGHUP):
                self._old_handlers[s] = signal.signal(s, self._raise_termination)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.stop_all()
        finally:
            for s, h in self._old_handlers.items():
                signal.signal(s, h)
            self._old_handlers.clear()


# ======================================================================================
# Instance ports
# ======================================================================================
def port_is_free(host: str, port: int, kind: int = socket.SOCK_STREAM) -> bool:
    """True if ``host:port`` can be bound now (TCP with SO_REUSEADDR, as the SITL binds)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


#: How long an instance handed out by :func:`find_free_instance` is kept from other callers, s:
#: the time from the check to the SITL's bind (interpreter start and imports; seconds on a
#: loaded machine). After that the bound ports themselves say the instance is taken.
INSTANCE_LEASE_S = 20.0


def _instance_lease_dir() -> Path:
    import tempfile
    d = Path(tempfile.gettempdir()) / f"foldquad-instances-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    return d


def find_free_instance(bind_host: str = "127.0.0.1", *, tcp_base_ports: Sequence[int] = (4560,),
                       udp_base_ports: Sequence[int] = (18570, 14580), first: int = 0,
                       max_instances: int = 100, lease_s: float = INSTANCE_LEASE_S) -> int:
    """Smallest instance N ≥ ``first`` whose ports are all free on ``bind_host``, leased to the caller.

    Defaults: the HIL TCP server port 4560+N and the vehicle's local UDP ports of the
    ground-station link, 18570+N and 14580+N (PX4 convention).

    Two callers checking at the same moment (two ``foldquad run``, parallel tests, campaign
    workers) would both see N free and the second SITL would fail to bind. So the choice is
    made under an exclusive ``flock`` on a file in ``$TMPDIR/foldquad-instances-<uid>/``, and
    the instance handed out is *leased* for ``lease_s`` (a file ``<ports>.<N>`` with that mtime):
    other callers skip it until the lease ends, by which time its ports are bound. The
    files hold no state beyond their mtimes; a crash leaves nothing that outlives a lease.
    A program that binds the ports without asking (a vehicle started by hand at the same
    moment) can still win the race: the SITL's bind error names the port.

    Raises
    ------
    RuntimeError
        No free instance in ``first .. first + max_instances − 1``.
    """
    import fcntl
    d = _instance_lease_dir()
    key = "-".join(str(int(p)) for p in (*tcp_base_ports, *udp_base_ports)) or "none"
    with open(d / ".lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        now = time.time()
        for n in range(first, first + max_instances):
            lease = d / f"{key}.{n}"   # per port set: callers with other base ports are independent
            try:
                if now - lease.stat().st_mtime < lease_s:
                    continue   # handed out a moment ago; its SITL may not have bound yet
            except FileNotFoundError:
                pass
            if all(port_is_free(bind_host, p + n, socket.SOCK_STREAM) for p in tcp_base_ports) and \
                    all(port_is_free(bind_host, p + n, socket.SOCK_DGRAM) for p in udp_base_ports):
                lease.touch()
                os.utime(lease, (now, now))
                return n
    raise RuntimeError(f"no free instance in {first}..{first + max_instances - 1} on {bind_host} "
                       f"(TCP {tuple(tcp_base_ports)}, UDP {tuple(udp_base_ports)} + N)")