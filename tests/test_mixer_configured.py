"""The board's mixer is configured, not omniscient (issue 16, item 5).

The SITL's mixer allocates with the airframe the board is configured with (the nominal file)
while the plant flies the true one; ``--true-airframe FILE`` on foldquad-sitl and the
campaign's mismatch factors change the plant only.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foldquad_core.airframe import load_airframe
from foldquad_core.messages import ActuatorCommand
from foldquad_sitl.simulator import Simulator, SimulatorConfig
from foldquad.campaign.mismatch import true_airframe

ROOT = Path(__file__).resolve().parents[1]


def _hover_wrench_torque(sim: Simulator, thrust_n: float) -> np.ndarray:
    """Body torque the motors produce for the wrench [thrust, 0, 0, 0] once they have settled."""
    sim.apply(ActuatorCommand(0, np.zeros(3), thrust_n, np.array(sim.servo_targets_rad), True))
    sim.advance(300)      # 0.3 s = 12 motor time constants: the motors are at their commands
    return (sim.allocation @ np.asarray(sim.motor_thrust_n))[1:]


def test_a_cog_error_reaches_the_allocation_only_through_a_configured_mixer():
    nominal = load_airframe()
    true = true_airframe(nominal, cog_error_m=(0.010, 0.0, 0.0))     # CoG 10 mm forward
    cfg = SimulatorConfig(initial_position_ned_m=(0.0, 0.0, -2.0))
    thrust = nominal.mass_kg * 9.80665
    omniscient = Simulator(true, cfg, np.random.default_rng(0), "X")
    configured = Simulator(true, cfg, np.random.default_rng(0), "X", mixer_airframe=nominal)
    tau_true_mixer = _hover_wrench_torque(omniscient, thrust)
    tau_nominal_mixer = _hover_wrench_torque(configured, thrust)
    # the true geometry's inverse: no torque left (to the float rounding of M M^-1)
    assert np.max(np.abs(tau_true_mixer)) < 1e-9
    # the nominal mixer puts equal thrusts on motors that sit about a CoG 10 mm forward of where
    # it believes: the thrust acts 10 mm behind the CoG -> pitch torque -T * 0.010 (FRD: nose down
    # is negative pitch torque): 9.8 N x 0.010 m = 0.098 N·m (to 1 %), all but the 0.1 N·m MPC limit
    assert tau_nominal_mixer[1] == pytest.approx(-thrust * 0.010, rel=0.01)
    assert abs(tau_nominal_mixer[0]) < 1e-6 and abs(tau_nominal_mixer[2]) < 1e-6


def test_an_equal_mixer_airframe_is_the_omniscient_mixer():
    af = load_airframe()
    sim = Simulator(af, SimulatorConfig(), np.random.default_rng(0), "X", mixer_airframe=load_airframe())
    assert sim.mixer_airframe is None          # equal files: one geometry, no second computation


def test_sitl_true_airframe_bad_file_is_one_line_exit_2():
    r = subprocess.run([sys.executable, "-m", "foldquad_sitl.sitl_process", "--true-airframe", "nosuchframe",
                        "--instance", "901"], capture_output=True, text=True, cwd=ROOT, timeout=60,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nosuchframe" in lines[0], lines
