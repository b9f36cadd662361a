"""A vehicle process with its tick's parts timed: ``python -m foldquad.bench.tick_probe PROCESS OUT -- ARGS``.

``PROCESS`` is ``sitl`` or ``fc``; ``ARGS`` are that process's own options. Before the
process's ``main`` builds anything, every target of the process's parts
(:data:`foldquad.bench.tick_parts.PARTS`) is replaced, on its module or class, by a wrapper
that times each call on the main thread with ``perf_counter_ns``, *exclusive* of the calls to
other wrapped targets it makes. When ``main`` returns, ``OUT`` (JSON) gets, per target, the
number of calls and the median exclusive time of one call, and the process's number of ticks
(calls of its :data:`~foldquad.bench.tick_parts.TICK_MARKERS` target); the exit code is
``main``'s. The wrapper costs ~0.3 µs per call, charged to the caller.
"""

from __future__ import annotations

import importlib
import inspect
import json
import sys
import threading
import time
from array import array
from collections.abc import Callable
from pathlib import Path

from foldquad.bench.tick_parts import REPLY_SEND_TARGET, TICK_MARKERS, WAIT_TARGET, parts_of

MAIN_MODULE = {"sitl": "foldquad_sitl.sitl_process", "fc": "firmware_model.fc_process"}


class TargetNotFound(LookupError):
    """A part's target does not exist (renamed or moved): the message names it."""


def resolve(target: str) -> tuple[object, str, object]:
    """(owner, attribute name, the attribute as stored) of ``"module:qualname"``."""
    module_name, _, qualname = target.partition(":")
    try:
        owner: object = importlib.import_module(module_name)
    except ImportError as exc:
        raise TargetNotFound(f"tick part target {target}: module {module_name} not importable ({exc})") from None
    *path, attr = qualname.split(".")
    for name in path:
        owner = getattr(owner, name, None)
        if owner is None:
            raise TargetNotFound(f"tick part target {target}: {module_name} has no {name}")
    try:
        stored = inspect.getattr_static(owner, attr)
    except AttributeError:
        raise TargetNotFound(f"tick part target {target}: {qualname} not found") from None
    return owner, attr, stored


class PartTimer:
    """Times calls of wrapped callables, each exclusive of the wrapped calls nested in it.

    ``clock``: a nanosecond clock, the wall's by default (``time.thread_time_ns``: this thread's CPU,
    as tools/controller_parts_cpu.py counts)."""

    def __init__(self, clock: Callable[[], int] = time.perf_counter_ns) -> None:
        self.samples: dict[str, array] = {}
        self._clock = clock
        self._stack: list[int] = []   # per open call: ns spent in wrapped calls nested in it
        self._thread = threading.get_ident()

    def wrap(self, target: str, fn: Callable) -> Callable:
        samples = self.samples.setdefault(target, array("q"))
        stack = self._stack
        clock = self._clock
        main_thread = self._thread
        get_ident = threading.get_ident

        def timed(*args, **kwargs):
            if get_ident() != main_thread:
                return fn(*args, **kwargs)
            stack.append(0)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                samples.append(dt - stack.pop())
                if stack:
                    stack[-1] += dt

        timed.__wrapped__ = fn
        timed.__name__ = getattr(fn, "__name__", "timed")
        return timed

    def install(self, target: str) -> None:
        """Replace ``target`` on its owner by its timed wrapper."""
        owner, attr, stored = resolve(target)
        if isinstance(stored, staticmethod):
            setattr(owner, attr, staticmethod(self.wrap(target, stored.__func__)))
        elif isinstance(stored, classmethod):
            setattr(owner, attr, classmethod(self.wrap(target, stored.__func__)))
        elif callable(stored):
            setattr(owner, attr, self.wrap(target, stored))
        else:
            raise TargetNotFound(f"tick part target {target}: not a function or method ({type(stored).__name__})")

    def summary(self) -> dict:
        """Per target: ``calls`` and ``median_ns`` (None when never called), ``total_ns``."""
        out = {}
        for target, s in self.samples.items():
            v = sorted(s)
            n = len(v)
            median = None if n == 0 else (v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2)
            out[target] = {"calls": n, "median_ns": median, "total_ns": int(sum(v))}
        return out


def install_probes(process: str) -> PartTimer:
    """A timer with every target of ``process``'s parts (and its tick marker) installed."""
    timer = PartTimer()
    targets = [t for p in parts_of(process) for t in p.targets]
    for extra in (TICK_MARKERS[process], *((WAIT_TARGET,) if process == "sitl" else (REPLY_SEND_TARGET,))):
        if extra not in targets:
            targets.append(extra)
    for t in targets:
        timer.install(t)
    return timer


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) < 2 or argv[0] not in MAIN_MODULE:
        print("usage: python -m foldquad.bench.tick_probe sitl|fc OUT.json -- PROCESS-ARGS", file=sys.stderr)
        return 2
    process, out = argv[0], Path(argv[1])
    rest = argv[2:]
    if rest[:1] == ["--"]:
        rest = rest[1:]
    try:
        timer = install_probes(process)
    except (TargetNotFound, ValueError) as exc:
        print(f"foldquad.bench.tick_probe: {exc}", file=sys.stderr)
        out.write_text(json.dumps({"process": process, "error": str(exc)}))
        return 2
    code = 1
    try:
        code = importlib.import_module(MAIN_MODULE[process]).main(rest)
    finally:
        summary = timer.summary()
        out.write_text(json.dumps({"process": process, "exit": code, "ticks": summary[TICK_MARKERS[process]]["calls"],
                                   "targets": summary}))
    return code


if __name__ == "__main__":
    sys.exit(main())
