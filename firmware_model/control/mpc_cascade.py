"""The MPC cascade: position MPC (10 Hz) → attitude MPC (100 Hz), one :class:`ControlLaw`.

The paper's scheme (``paper`` in the registry, :mod:`firmware_model.control.controllers`)
and this project's ``default`` are both this class: a preset is data — which parts of
the cascade are on and with which tuning (:class:`CascadeParts`, ``configs/tuning/controller.yaml``)
— not a fork of the code. With every part off the cascade is the paper's, tick for tick.

In ``switching`` mode the attitude model is swapped when a formation is commanded (the
paper's switching signal); in ``lpv`` mode the attitude MPC schedules its model on the
measured arm angles every tick.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from foldquad_core.airframe import Airframe
from foldquad_core.geometry import GeometryConstants, geometry_snapshot_scalar
from foldquad_core.tunables import validate
from firmware_model.control.attitude_mpc import AttitudeMpc
from firmware_model.control.control_law import ControlInput, ControlOutput
from firmware_model.control.position_mpc import PositionMpc

#: :class:`firmware_model.control.flight_controller.ControllerTuning` (not imported here:
#: flight_controller imports the registry, which imports this module).
ControllerTuning = Any


@dataclass(frozen=True)
class CascadeParts:
    """Which additions to the paper's cascade are on (each its own switch).

    With every switch off the cascade is the paper's scheme exactly. The parts are added
    by issue 16 one by one, each with its own tuning and MAVLink parameter; until then the
    ``default`` preset equals ``paper``.
    """

    def __post_init__(self) -> None:
        validate(self)


class MpcCascade:
    """Position MPC → attitude MPC, with the switchable parts of :class:`CascadeParts`.

    Parameters
    ----------
    name : str
        Registry name (``paper``, ``default``).
    airframe : Airframe
        The nominal airframe (mass, thrust limit, formations, LPV inertia model).
    tuning : ControllerTuning
    control_rate_hz : int
    initial_formation : str
    parts : CascadeParts
    """

    def __init__(self, name: str, airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int,
                 initial_formation: str, parts: CascadeParts) -> None:
        self.name = name
        self.parts = parts
        self.control_rate_hz = control_rate_hz
        inertias = {f.name: f.inertia_table_kgm2 for f in airframe.formations}
        att_tuning = dataclasses.replace(tuning.attitude, initial_formation=initial_formation)
        geo = GeometryConstants.from_airframe(airframe)   # airframe-only numbers, once

        def lpv_inertia(th: np.ndarray) -> np.ndarray:
            inertia = geometry_snapshot_scalar(th.tolist(), geo)[2]
            return np.array((inertia[0], inertia[4], inertia[8]))

        self.model_mode = tuning.attitude.model_mode
        self.attitude_mpc = AttitudeMpc(att_tuning, inertias, inertia_fn=lpv_inertia)
        self.position_mpc = PositionMpc(tuning.position, airframe.mass_kg, airframe.max_total_thrust_n)
        self._att_ref = np.zeros(3)
        self._thrust_n = 0.0

    # -- ControlLaw ------------------------------------------------------------------
    @property
    def model(self) -> str:
        return self.attitude_mpc.formation if self.model_mode == "switching" else "LPV"

    @property
    def solver_failures(self) -> tuple[int, int]:
        return int(self.attitude_mpc.failures), int(self.position_mpc.stats["failures"])

    def formation_commanded(self, name: str) -> None:
        if self.model_mode == "switching":
            self.attitude_mpc.select_formation(name)

    def reset(self) -> None:
        """Nothing to forget with every part off (the MPCs carry no integrator)."""

    def step(self, inp: ControlInput) -> ControlOutput:
        pos_us = math.nan
        pos_fallback = False
        eul = inp.euler_rad
        if inp.new_reference and inp.reference is not None:
            est = inp.estimate
            win = inp.reference
            state8 = np.concatenate([est.position_ned_m, est.velocity_ned_m_s, eul[:2]])
            out = self.position_mpc.step(state8, win.positions_ned_m, win.velocities_ned_m_s,
                                         yaw_rad=eul[2], yaw_reference_rad=0.0)
            self._att_ref = np.array([out.roll_rad, out.pitch_rad, out.yaw_rad])
            self._thrust_n = float(out.thrust_n)
            pos_us = out.solve_time_s * 1e6
            pos_fallback = out.fallback
        att = self.attitude_mpc.step(np.array(eul), inp.euler_rates_rad_s, self._att_ref, inp.arm_angles_rad)
        return ControlOutput(self._thrust_n, att.torque_nm, self._att_ref, self.model, att.solve_time_s * 1e6,
                             pos_us, att.fallback, pos_fallback)

    def attitude_step(self, euler_rad: np.ndarray, euler_rates_rad_s: np.ndarray,
                      reference_euler_rad: np.ndarray, arm_angles_rad: np.ndarray) -> ControlOutput:
        att = self.attitude_mpc.step(euler_rad, euler_rates_rad_s, reference_euler_rad, arm_angles_rad)
        return ControlOutput(0.0, att.torque_nm, np.asarray(reference_euler_rad, dtype=float), self.model,
                             att.solve_time_s * 1e6, math.nan, att.fallback, False)


__all__ = ["CascadeParts", "MpcCascade"]
