"""The hot-path versions of plant and link functions equal their readable references.

Each fast path (fused RK4, scalar geometry, scalar mixer, direct payload packing) is
checked against the function it replaces, on random inputs: bit-identical where the
floating-point operations are the same, else within a stated rounding tolerance.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from foldquad_sitl.rigid_body import RigidBodyParams, rk4_step, rk4_step_reference


def _random_state(rng: random.Random) -> tuple[float, ...]:
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(v * v for v in q))
    return tuple([rng.uniform(-5.0, 5.0) for _ in range(6)] + [v / n for v in q]
                 + [rng.uniform(-5.0, 5.0) for _ in range(3)])


def test_fused_rk4_is_bit_identical_to_the_reference():
    # GIVEN a full (non-diagonal) inertia, drag and wind, random states and inputs
    rng = random.Random(7)
    p = RigidBodyParams(1.0, (0.0042, 1e-5, 2e-5, 1e-5, 0.0043, 3e-5, 2e-5, 3e-5, 0.0078),
                        (238.0, -0.5, -0.6, -0.5, 232.0, -0.9, -0.6, -0.9, 128.0), 0.01,
                        (1.0, -0.5, 0.2), 9.81)
    for _ in range(2000):
        s = _random_state(rng)
        args = (s, 0.001, rng.uniform(0.0, 20.0), rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1),
                rng.uniform(-0.1, 0.1), p)
        # THEN the fused step does the same float operations: exactly equal, no tolerance
        assert rk4_step(*args) == rk4_step_reference(*args)
