"""``all_finite``: is every element finite, for the tick's small vectors.

``numpy.all(numpy.isfinite(v))`` on a 3- or 4-vector spends ~1.5-2.5 µs in numpy's dispatch
(an ``isfinite`` array, then a reduction through ``_wrapreduction``) for three comparisons;
the controller and the plant make ~20 such checks a tick (estimates, commands, arms, the
observers' measurements, the MPCs' solutions). A Python ``all`` over ``math.isfinite`` of the
vector's ``tolist()`` says the same in ~0.3 µs (``foldquad bench hotpaths``; tested equal to
numpy's on NaN, ±inf, empty, 2-D and sequence inputs).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

_isfinite = math.isfinite


def all_finite(values: np.ndarray | Iterable[float]) -> bool:
    """True when every element of ``values`` (an array of any shape, or a flat sequence of
    numbers) is finite — neither NaN nor ±inf — as ``bool(numpy.all(numpy.isfinite(values)))``
    says; True for no elements."""
    if isinstance(values, np.ndarray):
        values = values.tolist() if values.ndim == 1 else values.ravel().tolist()
    return all(map(_isfinite, values))
