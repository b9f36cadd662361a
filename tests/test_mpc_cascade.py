"""firmware_model/control/mpc_cascade.py: the torque observer's anti-windup test in plain floats
(``torque_at_bound``) and the bound it is given, which follows the attitude MPC's tuning; the
per-tick messages between the controller and its law, whose ``__init__`` is written by hand."""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import math

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad_core.messages import ActuatorStatus, StateEstimate
from firmware_model.control.control_law import ControlInput, ControlOutput
from firmware_model.control.flight_controller import ControllerTelemetry, ControllerTuning, FlightController
from firmware_model.control.mpc_cascade import MpcCascade, torque_at_bound

TICK_US = 10_000


def test_torque_at_bound_answers_as_numpys_any_abs_comparison():
    # GIVEN the default box less the 1e-6 margin, and per axis the values around it, NaN and the infinities
    bound = np.asarray((0.1, 0.1, 0.1)) - 1e-6
    b = float(bound[0])
    values = (0.0, b - 1e-12, -(b - 1e-12), b, -b, b + 1e-12, math.nan, math.inf, -math.inf)
    # WHEN every 3-vector of them is tested
    # THEN the answer is numpy's np.any(np.abs(tau) >= bound) on all 729 (the code it replaces)
    for tau in itertools.product(values, repeat=3):
        t = np.array(tau)
        assert torque_at_bound(t.tolist(), tuple(bound.tolist())) == bool(np.any(np.abs(t) >= bound)), tau
    # by hand: exactly at the bound is at it (>=), a hair inside is not, NaN is never
    assert torque_at_bound([0.0, -b, 0.0], (b, b, b))
    assert not torque_at_bound([b - 1e-12, 0.0, -(b - 1e-12)], (b, b, b))
    assert not torque_at_bound([math.nan, math.nan, math.nan], (b, b, b))
    # each axis has its own bound
    assert torque_at_bound([0.0, 0.0, 0.05], (1.0, 1.0, 0.05)) and not torque_at_bound([0.05, 0.0, 0.0], (1.0, 1.0, 0.06))


def _estimate(t_us: int, z_m: float, roll_rad: float = 0.0) -> StateEstimate:
    q = np.array([math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad), 0.0, 0.0])
    return StateEstimate(t_us, np.array([0.0, 0.0, z_m]), np.zeros(3), q, np.zeros(3))


def test_the_torque_observer_freezes_at_the_bound_of_the_attitude_mpc_in_place():
    af = load_airframe()
    tuning = ControllerTuning.load(controller="default")
    ctrl = FlightController(af, tuning, 100, "X")
    law = ctrl.law
    assert isinstance(law, MpcCascade) and law.torque_observer is not None
    hover_each_n = af.mass_kg * GRAVITY_M_S2 / 4
    ctrl.armed = True
    ctrl.set_waypoints([])
    ctrl.hold_at(np.array([0.0, 0.0, -2.0]))
    tick = 0

    def fly(ticks: int, roll_rad: float) -> None:
        nonlocal tick
        for _ in range(ticks):
            t_us = tick * TICK_US
            # armed on the ground (z 0), then 2 m up: airborne, the observer learns unless saturated
            z = 0.0 if tick == 0 else -2.0
            ctrl.step(_estimate(t_us, z, roll_rad),
                      ActuatorStatus(t_us, np.full(4, hover_each_n), ctrl.servo_targets_rad.copy()))
            tick += 1

    # GIVEN a level hover with the shipped 0.1 N m box: the torque stays far inside it
    fly(50, 0.0)
    assert law.torque_observer.frozen_updates == 0
    # WHEN the attitude MPC is replaced by one with a 0.005 N m box (its minimum; as a PARAM_SET of
    # MPC_ATT_TAU_MAX swaps it) and the vehicle is rolled 0.2 rad, so the MPC asks for its full box
    small = dataclasses.replace(tuning.attitude, torque_limit_nm=(0.005, 0.005, 0.005))
    new = FlightController(af, dataclasses.replace(tuning, attitude=small), 100, "X").attitude_mpc
    new.carry_state_from(ctrl.attitude_mpc)
    ctrl.attitude_mpc = new
    fly(100, 0.2)
    # THEN the observer stops learning once the torque reaches the new box less 1e-6 (with the old
    # bound, 0.1 - 1e-6, it never would: |tau| <= 0.005 now); most of the 100 ticks are at the box
    roll_torque = abs(float(new.torque_estimate_nm[0]))
    assert roll_torque >= 0.005 - 1e-6, roll_torque
    assert law.torque_observer.frozen_updates >= 50, law.torque_observer.frozen_updates


@pytest.mark.parametrize("cls", [ControlInput, ControlOutput, ControllerTelemetry])
def test_the_fast_init_of_a_per_tick_message_is_the_dataclass_one(cls):
    # GIVEN the message's dataclass fields (names, order, defaults)
    fields = dataclasses.fields(cls)
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    # THEN its __init__ (foldquad_core.dict_init) takes exactly them, in order, with the same defaults
    assert [p.name for p in params] == [f.name for f in fields]
    assert [p.default for p in params] == [inspect.Parameter.empty if f.default is dataclasses.MISSING
                                           else f.default for f in fields]
    # WHEN one is built by position and another through dataclasses.replace
    values = [object() for _ in fields]
    msg = cls(*values)
    # THEN each field holds its argument, the instance stays frozen, and replace builds an equal one
    assert all(getattr(msg, f.name) is v for f, v in zip(fields, values))
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(msg, fields[0].name, 1.0)
    assert dataclasses.replace(msg) == msg and dataclasses.replace(msg, **{fields[0].name: 2.0}) != msg


def test_dict_init_refuses_what_it_does_not_handle():
    import dataclasses as dc
    from foldquad_core.dict_init import dict_init

    class Plain:
        pass

    @dc.dataclass(frozen=True)          # has the dataclass's own __init__
    class WithInit:
        a: int

    @dc.dataclass(frozen=True, init=False)
    class WithFactory:
        a: list = dc.field(default_factory=list)

    for cls, word in ((Plain, "not a dataclass"), (WithInit, "own __init__"), (WithFactory, "default_factory")):
        with pytest.raises(TypeError, match=word):
            dict_init(cls)
