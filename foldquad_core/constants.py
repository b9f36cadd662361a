"""Physical constants and this vehicle's MAVLink conventions: each declared once, here.

Both processes and the applications import them from this module; a second literal
of any of these values elsewhere in the packages is a bug (``tests/test_constants.py``
looks for one).
"""

from __future__ import annotations

#: Gravity of the model, m/s² (plant, controller, benchmarks): the paper's value.
GRAVITY_M_S2 = 9.81

#: Standard gravity g0, m/s²: only the unit of MAVLink's milli-g fields (HIL_STATE_QUATERNION
#: xacc/yacc/zacc), a definition, not the model's gravity.
STANDARD_GRAVITY_M_S2 = 9.80665

#: The formation-change command: MAV_CMD_USER_1 (param1 formation index, param2 time limit, s).
MAV_CMD_FORMATION = 31010

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming / disarming (PX4's magic number).
FORCE_ARM_MAGIC = 21196.0

__all__ = ["FORCE_ARM_MAGIC", "GRAVITY_M_S2", "MAV_CMD_FORMATION", "STANDARD_GRAVITY_M_S2"]
