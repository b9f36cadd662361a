"""``foldquad bench rebuild``: what a solver rebuild costs, whole and per piece, with one BLAS
thread (as the vehicle processes run) against OpenBLAS's default pool.

A rebuilding PARAM_SET is built in pieces between ticks (firmware_model/parameters.py); this
times each piece (``next`` of the :data:`~firmware_model.parameters.SolverBuild`) and the whole
build, for the attitude and the position MPC, ``builds`` times each. The BLAS thread limit is
process-wide, so each setting runs in a child process of its own; the baseline (the default
pool) is measured in the same invocation.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence

import numpy as np

from foldquad_core.process_priority import BLAS_THREAD_VARS

#: Builds timed per MPC and setting (the first, which warms caches, is left out).
DEFAULT_BUILDS = 40


def _time_builds(builds: int) -> dict:
    from foldquad_core.airframe import load_airframe
    from firmware_model.control.flight_controller import ControllerTuning, FlightController
    from firmware_model.parameters import prepare_attitude_mpc, prepare_position_mpc

    tuning = ControllerTuning.load()
    ctrl = FlightController(load_airframe(), tuning, 100, "X")
    out = {}
    for name, prepare, t in (("attitude", prepare_attitude_mpc, tuning.attitude),
                             ("position", prepare_position_mpc, tuning.position)):
        pieces, wholes = [], []
        for i in range(builds + 1):
            build = prepare(ctrl, t)
            times = []
            while True:
                t0 = time.perf_counter()
                try:
                    next(build)
                except StopIteration:
                    times.append(time.perf_counter() - t0)
                    break
                times.append(time.perf_counter() - t0)
            if i:                                   # the first build warms caches: not counted
                pieces += times
                wholes.append(sum(times))
        p, w = np.array(pieces) * 1e3, np.array(wholes) * 1e3
        out[name] = {"pieces_per_build": len(pieces) // builds,
                     "piece_p50_ms": round(float(np.median(p)), 3), "piece_max_ms": round(float(p.max()), 3),
                     "whole_p50_ms": round(float(np.median(w)), 3), "whole_max_ms": round(float(w.max()), 3)}
    return out


def _child(blas_threads: int, builds: int) -> dict:
    if blas_threads > 0:
        from foldquad_core.process_priority import limit_blas_threads
        limit_blas_threads(blas_threads)
    from threadpoolctl import threadpool_info
    r = _time_builds(builds)
    r["blas_threads"] = [lib.get("num_threads") for lib in threadpool_info() if lib.get("user_api") == "blas"]
    return r


def run_bench(builds: int = DEFAULT_BUILDS, json_output: bool = False) -> dict:
    """Both settings, each in a child process; prints the table (or JSON) and returns it."""
    res = {}
    # the default pool's child without the BLAS thread variables: the foldquad command sets them to
    # 1 before numpy loads (foldquad_core/one_blas_thread.py), and its children inherit them
    default_env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARS}
    for label, n in (("default_pool", 0), ("one_thread", 1)):
        cp = subprocess.run([sys.executable, "-m", "foldquad.bench.rebuild", "--child", str(n), "--builds",
                             str(builds)], capture_output=True, text=True, check=True, timeout=600,
                            env=default_env)
        res[label] = json.loads(cp.stdout)
    if json_output:
        print(json.dumps(res, indent=2))
        return res
    print(f"solver rebuild, {builds} builds each (ms; a piece = one call between two ticks)")
    print(f"{'':22}{'BLAS threads':>14}{'piece p50':>11}{'piece max':>11}{'whole p50':>11}{'whole max':>11}")
    for mpc in ("attitude", "position"):
        for label in ("default_pool", "one_thread"):
            r = res[label][mpc]
            print(f"{mpc + ' ' + label:22}{str(res[label]['blas_threads']):>14}{r['piece_p50_ms']:>11.3f}"
                  f"{r['piece_max_ms']:>11.3f}{r['whole_p50_ms']:>11.3f}{r['whole_max_ms']:>11.3f}")
        d, o = res["default_pool"][mpc], res["one_thread"][mpc]
        print(f"{mpc}: default pool / one thread = {d['whole_p50_ms'] / o['whole_p50_ms']:.2f}x (whole p50), "
              f"{d['whole_max_ms'] / o['whole_max_ms']:.2f}x (whole max); {o['pieces_per_build']} pieces per build")
    return res


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m foldquad.bench.rebuild")
    p.add_argument("--child", type=int, default=None, help="(internal) time the builds at this many BLAS "
                                                           "threads, 0 = the default pool; print JSON")
    p.add_argument("--builds", type=int, default=DEFAULT_BUILDS)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(args.child, args.builds)))
    else:
        run_bench(args.builds, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
