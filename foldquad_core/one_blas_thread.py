"""Imported for its effect, before numpy: every BLAS that loads from then on starts with one thread.

numpy's OpenBLAS creates its thread pool when it loads and reads the size from the
environment then (:data:`foldquad_core.process_priority.BLAS_THREAD_VARS`). The vehicle
processes run on one BLAS thread anyway (:func:`~foldquad_core.process_priority.limit_blas_threads`,
small matrices: a second thread only costs), but limited after the load the pool has already
been started, and on this 2-core machine that start cost ~0.1 s of CPU per process:
``foldquad bench startup`` measured ``foldquad-fc``'s start at 0.33-0.34 s of CPU with the pool
and 0.22-0.23 s without it (issue 19). The entry modules of foldquad-sitl, foldquad-fc and
foldquad import this first; the processes they start (the vehicle pair of ``foldquad run``, a
campaign's Dask workers, which fly in process) inherit the environment.

A process that wants more BLAS threads later still can: ``threadpoolctl.threadpool_limits``.
"""

from __future__ import annotations

import os

from foldquad_core.process_priority import BLAS_THREAD_VARS

for _var in BLAS_THREAD_VARS:
    os.environ[_var] = "1"
