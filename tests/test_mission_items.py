"""Mission items: wire → typed local-NED items, and every MAV_MISSION_RESULT rejection."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

from foldquad_core.mavlink2 import mavlink2

from foldquad_core.geo import HomePosition, global_to_ned, ned_to_global  # noqa: E402
from firmware_model.mission.items import (  # noqa: E402
    ChangeFormation,
    ChangeSpeed,
    Jump,
    Land,
    LoiterTime,
    MavCmd,
    MavFrame,
    Mission,
    MissionLimits,
    MissionRejection,
    MissionResult,
    MissionState,
    MissionType,
    RawMissionItem,
    ReturnToLaunch,
    SetArmActuators,
    Takeoff,
    Waypoint,
    normalised_to_arm_angle_rad,
    validate_item,
    validate_mission,
)

HOME = HomePosition(47.397742, 8.545594, 488.0)
LIMITS = MissionLimits(max_items=20, max_altitude_m=30.0, min_altitude_m=0.0,
                       max_distance_from_home_m=100.0, max_speed_m_s=4.0)
NAN = float("nan")
REL = MavFrame.GLOBAL_RELATIVE_ALT


def check(raw: RawMissionItem, count: int = 10, names: tuple[str, ...] = ("X", "H", "Y", "T")):
    return validate_item(raw, mission_count=count, limits=LIMITS, home=HOME, formation_names=names)


def latlon(north_m: float, east_m: float) -> tuple[float, float]:
    lat, lon, _ = ned_to_global(north_m, east_m, 0.0, HOME)
    return lat, lon


# --------------------------------------------------------------------------------------
# the IntEnums mirror pymavlink's numbers
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("enum, prefix", [
    (MavFrame, "MAV_FRAME_"), (MavCmd, "MAV_CMD_"), (MissionResult, "MAV_MISSION_"),
    (MissionType, "MAV_MISSION_TYPE_"), (MissionState, "MISSION_STATE_"),
])
def test_enums_equal_pymavlink_constants(enum, prefix: str) -> None:
    renamed = {"INVALID_PARAM5_X": "INVALID_PARAM5_X", "INVALID_PARAM6_Y": "INVALID_PARAM6_Y"}
    for member in enum:
        name = prefix + renamed.get(member.name, member.name)
        assert getattr(mavlink2, name) == member.value, name


def test_pure_modules_do_not_import_pymavlink() -> None:
    code = ("import sys, firmware_model.mission.items, foldquad_core.mission_wire, foldquad_core.geo; "
            "sys.exit(any(m.startswith('pymavlink') for m in sys.modules))")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# --------------------------------------------------------------------------------------
# conversions
# --------------------------------------------------------------------------------------
def test_waypoint_relative_alt_to_ned() -> None:
    # GIVEN a waypoint 4 m north, 3 m east at 2 m above home, hold 1.5 s, radius 0.3 m,
    # yaw 270° THEN NED (4, 3, -2) (1e-6 m: exact inverse mappings), yaw -90° in rad.
    lat, lon = latlon(4.0, 3.0)
    item = check(RawMissionItem(seq=1, frame=REL, command=MavCmd.NAV_WAYPOINT, param1=1.5, param2=0.3,
                                param4=270.0, x=lat, y=lon, z=2.0))
    assert isinstance(item, Waypoint)
    assert item.position_ned_m == pytest.approx((4.0, 3.0, -2.0), abs=1e-6)
    assert (item.seq, item.hold_time_s, item.acceptance_radius_m) == (1, 1.5, 0.3)
    assert item.yaw_rad == pytest.approx(-math.pi / 2)


@pytest.mark.parametrize("frame", [MavFrame.GLOBAL, MavFrame.GLOBAL_INT])
def test_waypoint_amsl_altitude(frame: int) -> None:
    # 490 m AMSL with home at 488 m → 2 m above home → down -2 m.
    lat, lon = latlon(-1.0, 2.0)
    item = check(RawMissionItem(seq=0, frame=frame, command=16, x=lat, y=lon, z=490.0))
    assert item.position_ned_m == pytest.approx((-1.0, 2.0, -2.0), abs=1e-6)


def test_int_frames_are_synonyms() -> None:
    lat, lon = latlon(5.0, 5.0)
    a = check(RawMissionItem(seq=0, frame=MavFrame.GLOBAL_RELATIVE_ALT, command=16, x=lat, y=lon, z=3.0))
    b = check(RawMissionItem(seq=0, frame=MavFrame.GLOBAL_RELATIVE_ALT_INT, command=16, x=lat, y=lon, z=3.0))
    assert a == b


def test_local_ned_is_taken_as_is() -> None:
    item = check(RawMissionItem(seq=0, frame=MavFrame.LOCAL_NED, command=16, x=4.0, y=-4.0, z=-2.0))
    assert item.position_ned_m == (4.0, -4.0, -2.0)


def test_optional_params_default() -> None:
    # 0 or NaN hold/radius/yaw mean "default": hold 0 s, radius None, yaw None.
    for v in (0.0, NAN):
        item = check(RawMissionItem(seq=0, frame=1, command=16, param1=v, param2=v, param4=NAN, z=-1.0))
        assert (item.hold_time_s, item.acceptance_radius_m, item.yaw_rad) == (0.0, None, None)


def test_takeoff_land_loiter_rtl() -> None:
    t = check(RawMissionItem(seq=0, frame=REL, command=MavCmd.NAV_TAKEOFF, x=NAN, y=NAN, z=2.0))
    assert t == Takeoff(seq=0, down_m=-2.0)
    lat, lon = latlon(1.0, -1.0)
    lo = check(RawMissionItem(seq=1, frame=REL, command=MavCmd.NAV_LOITER_TIME, param1=15.0, x=lat, y=lon, z=2.0))
    assert isinstance(lo, LoiterTime) and lo.loiter_time_s == 15.0
    assert lo.position_ned_m == pytest.approx((1.0, -1.0, -2.0), abs=1e-6)
    here = check(RawMissionItem(seq=2, frame=REL, command=MavCmd.NAV_LAND, x=0.0, y=0.0))
    assert here == Land(seq=2, horizontal_ned_m=None)
    there = check(RawMissionItem(seq=2, frame=REL, command=MavCmd.NAV_LAND, x=lat, y=lon, z=NAN))
    assert there.horizontal_ned_m == pytest.approx((1.0, -1.0), abs=1e-6)
    local_origin = check(RawMissionItem(seq=2, frame=MavFrame.LOCAL_NED, command=MavCmd.NAV_LAND))
    assert local_origin.horizontal_ned_m == (0.0, 0.0)  # LOCAL_NED (0, 0) is a real place
    assert check(RawMissionItem(seq=3, frame=2, command=20)) == ReturnToLaunch(seq=3)


def test_do_items() -> None:
    assert check(RawMissionItem(seq=0, frame=2, command=178, param1=1, param2=2.5, param3=-1)) == \
        ChangeSpeed(seq=0, speed_m_s=2.5)
    assert check(RawMissionItem(seq=0, frame=2, command=178, param1=0, param2=-2)) == \
        ChangeSpeed(seq=0, speed_m_s=None)
    assert check(RawMissionItem(seq=5, frame=2, command=177, param1=2, param2=3)) == \
        Jump(seq=5, target_seq=2, repeat_count=3)
    f = check(RawMissionItem(seq=4, frame=2, command=31010, param1=3, param2=0.8, autocontinue=0))
    assert f == ChangeFormation(seq=4, autocontinue=False, formation_index=3, formation_name="T",
                                transition_time_limit_s=0.8)
    assert check(RawMissionItem(seq=4, frame=2, command=31010, param1=1)).transition_time_limit_s is None
    a = check(RawMissionItem(seq=1, frame=2, command=187, param1=-1, param2=NAN, param3=0.5, param4=1,
                             x=NAN, y=0.0))
    assert a == SetArmActuators(seq=1, normalised_angles=(-1.0, None, 0.5, 1.0))
    # DO items are also accepted in a global frame (ArduPilot-style files)
    assert isinstance(check(RawMissionItem(seq=0, frame=REL, command=31010, param1=0)), ChangeFormation)


def test_custom_formation_list() -> None:
    f = check(RawMissionItem(seq=0, frame=2, command=31010, param1=1), names=("X", "T"))
    assert f.formation_name == "T"
    r = check(RawMissionItem(seq=0, frame=2, command=31010, param1=2), names=("X", "T"))
    assert r.result == MissionResult.INVALID_PARAM1


def test_normalised_arm_angle_mapping() -> None:
    assert normalised_to_arm_angle_rad(-1.0) == 0.0
    assert normalised_to_arm_angle_rad(0.0) == pytest.approx(math.pi / 4)
    assert normalised_to_arm_angle_rad(1.0) == pytest.approx(math.pi / 2)


# --------------------------------------------------------------------------------------
# rejections
# --------------------------------------------------------------------------------------
_LAT, _LON = latlon(3.0, 3.0)
_FAR_N_LAT, _ = latlon(150.0, 0.0)
_, _FAR_E_LON = latlon(0.0, 150.0)
R = MissionResult

REJECTIONS = [
    # (description, raw item, expected result)
    ("terrain frame", RawMissionItem(0, 10, 16, x=_LAT, y=_LON, z=2), R.UNSUPPORTED_FRAME),
    ("local ENU frame", RawMissionItem(0, 4, 16, z=2), R.UNSUPPORTED_FRAME),
    ("waypoint in MISSION frame", RawMissionItem(0, 2, 16, z=2), R.UNSUPPORTED_FRAME),
    ("unknown command", RawMissionItem(0, 3, 183, x=_LAT, y=_LON, z=2), R.UNSUPPORTED),
    ("fence item in a mission", RawMissionItem(0, 3, 16, x=_LAT, y=_LON, z=2, mission_type=1), R.UNSUPPORTED),
    ("negative hold time", RawMissionItem(0, 3, 16, param1=-1, x=_LAT, y=_LON, z=2), R.INVALID_PARAM1),
    ("infinite hold time", RawMissionItem(0, 3, 16, param1=math.inf, x=_LAT, y=_LON, z=2), R.INVALID_PARAM1),
    ("negative acceptance radius", RawMissionItem(0, 3, 16, param2=-0.5, x=_LAT, y=_LON, z=2), R.INVALID_PARAM2),
    ("infinite yaw", RawMissionItem(0, 3, 16, param4=math.inf, x=_LAT, y=_LON, z=2), R.INVALID_PARAM4),
    ("NaN latitude", RawMissionItem(0, 3, 16, x=NAN, y=_LON, z=2), R.INVALID_PARAM5_X),
    ("latitude beyond 90", RawMissionItem(0, 3, 16, x=90.5, y=_LON, z=2), R.INVALID_PARAM5_X),
    ("NaN longitude", RawMissionItem(0, 3, 16, x=_LAT, y=NAN, z=2), R.INVALID_PARAM6_Y),
    ("longitude beyond 180", RawMissionItem(0, 3, 16, x=_LAT, y=180.5, z=2), R.INVALID_PARAM6_Y),
    ("NaN altitude", RawMissionItem(0, 3, 16, x=_LAT, y=_LON, z=NAN), R.INVALID_PARAM7),
    ("too high", RawMissionItem(0, 3, 16, x=_LAT, y=_LON, z=30.5), R.INVALID_PARAM7),
    ("below home", RawMissionItem(0, 3, 16, x=_LAT, y=_LON, z=-0.5), R.INVALID_PARAM7),
    ("too far north", RawMissionItem(0, 3, 16, x=_FAR_N_LAT, y=HOME.longitude_deg, z=2), R.INVALID_PARAM5_X),
    ("too far east", RawMissionItem(0, 3, 16, x=HOME.latitude_deg, y=_FAR_E_LON, z=2), R.INVALID_PARAM6_Y),
    ("local too far", RawMissionItem(0, 1, 16, x=80, y=-90, z=-2), R.INVALID_PARAM6_Y),
    ("loiter time NaN", RawMissionItem(0, 3, 19, param1=NAN, x=_LAT, y=_LON, z=2), R.INVALID_PARAM1),
    ("loiter time negative", RawMissionItem(0, 3, 19, param1=-3, x=_LAT, y=_LON, z=2), R.INVALID_PARAM1),
    ("take-off to 0 m", RawMissionItem(0, 3, 22, z=0.0), R.INVALID_PARAM7),
    ("take-off too high", RawMissionItem(0, 3, 22, z=31.0), R.INVALID_PARAM7),
    ("take-off in MISSION frame", RawMissionItem(0, 2, 22, z=2.0), R.UNSUPPORTED_FRAME),
    ("land half NaN", RawMissionItem(0, 3, 21, x=NAN, y=_LON), R.INVALID_PARAM5_X),
    ("speed type climb", RawMissionItem(0, 2, 178, param1=2, param2=1), R.INVALID_PARAM1),
    ("speed NaN", RawMissionItem(0, 2, 178, param1=1, param2=NAN), R.INVALID_PARAM2),
    ("speed too fast", RawMissionItem(0, 2, 178, param1=1, param2=4.5), R.INVALID_PARAM2),
    ("speed zero", RawMissionItem(0, 2, 178, param1=1, param2=0), R.INVALID_PARAM2),
    ("speed -1 (no change)", RawMissionItem(0, 2, 178, param1=1, param2=-1), R.INVALID_PARAM2),
    ("jump beyond count", RawMissionItem(0, 2, 177, param1=10, param2=1), R.INVALID_PARAM1),
    ("jump negative", RawMissionItem(0, 2, 177, param1=-1, param2=1), R.INVALID_PARAM1),
    ("jump to itself", RawMissionItem(3, 2, 177, param1=3, param2=1), R.INVALID_PARAM1),
    ("jump target not integer", RawMissionItem(0, 2, 177, param1=1.5, param2=1), R.INVALID_PARAM1),
    ("jump repeat NaN", RawMissionItem(0, 2, 177, param1=1, param2=NAN), R.INVALID_PARAM2),
    ("jump repeat negative (forever)", RawMissionItem(0, 2, 177, param1=1, param2=-1), R.INVALID_PARAM2),
    ("formation index NaN", RawMissionItem(0, 2, 31010, param1=NAN), R.INVALID_PARAM1),
    ("formation index fractional", RawMissionItem(0, 2, 31010, param1=1.5), R.INVALID_PARAM1),
    ("formation index out of range", RawMissionItem(0, 2, 31010, param1=4), R.INVALID_PARAM1),
    ("formation index negative", RawMissionItem(0, 2, 31010, param1=-1), R.INVALID_PARAM1),
    ("formation time limit negative", RawMissionItem(0, 2, 31010, param1=0, param2=-1), R.INVALID_PARAM2),
    ("actuator 1 out of range", RawMissionItem(0, 2, 187, param1=1.5, param2=NAN, param3=NAN, param4=NAN), R.INVALID_PARAM1),
    ("actuator 2 out of range", RawMissionItem(0, 2, 187, param1=0, param2=-1.01), R.INVALID_PARAM2),
    ("actuator 3 infinite", RawMissionItem(0, 2, 187, param3=math.inf), R.INVALID_PARAM3),
    ("actuator 4 out of range", RawMissionItem(0, 2, 187, param4=2.0), R.INVALID_PARAM4),
    ("actuator 5 does not exist", RawMissionItem(0, 2, 187, x=0.3), R.INVALID_PARAM5_X),
    ("actuator 6 does not exist", RawMissionItem(0, 2, 187, y=-0.3), R.INVALID_PARAM6_Y),
    ("actuator index 1", RawMissionItem(0, 2, 187, z=1), R.INVALID_PARAM7),
]


@pytest.mark.parametrize("what, raw, expected", REJECTIONS, ids=[r[0] for r in REJECTIONS])
def test_rejections(what: str, raw: RawMissionItem, expected: MissionResult) -> None:
    result = check(raw)
    assert isinstance(result, MissionRejection), what
    assert result.result == expected, result.reason
    assert result.seq == raw.seq
    assert result.reason  # a human-readable explanation for logs / STATUSTEXT


# --------------------------------------------------------------------------------------
# whole missions
# --------------------------------------------------------------------------------------
def _square_raw() -> list[RawMissionItem]:
    c = [latlon(0, 0), latlon(4, 0), latlon(4, 4), latlon(0, 4)]
    items = [RawMissionItem(0, REL, 22, z=2.0)]
    for lat, lon in c:
        items.append(RawMissionItem(len(items), REL, 16, x=lat, y=lon, z=2.0))
        items.append(RawMissionItem(len(items), 2, 31010, param1=len(items) % 4))
    items.append(RawMissionItem(len(items), 2, 177, param1=1, param2=1))
    items.append(RawMissionItem(len(items), REL, 21))
    return items


def test_validate_mission_accepts_and_keeps_wire_items() -> None:
    raw = _square_raw()
    m = validate_mission(raw, LIMITS, HOME)
    assert isinstance(m, Mission)
    assert m.count == len(raw) and m.raw_items == tuple(raw) and m.home == HOME
    assert [it.seq for it in m.items] == list(range(len(raw)))
    corners = [it.position_ned_m for it in m.items if isinstance(it, Waypoint)]
    expected = [(0, 0, -2), (4, 0, -2), (4, 4, -2), (0, 4, -2)]
    for got, want in zip(corners, expected, strict=True):
        assert got == pytest.approx(want, abs=1e-6)  # exact inverse mappings


def test_mission_is_immutable() -> None:
    m = validate_mission(_square_raw(), LIMITS, HOME)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.items[1].position_ned_m = (0.0, 0.0, 0.0)  # type: ignore[misc]
    assert isinstance(m.items, tuple) and isinstance(m.raw_items, tuple)


def test_validate_mission_no_space_and_sequence() -> None:
    raw = [RawMissionItem(i, 2, 20) for i in range(21)]
    r = validate_mission(raw, LIMITS, HOME)
    assert r.result == MissionResult.NO_SPACE and r.seq is None
    r = validate_mission([RawMissionItem(0, 2, 20), RawMissionItem(2, 2, 20)], LIMITS, HOME)
    assert (r.result, r.seq) == (MissionResult.INVALID_SEQUENCE, 2)


def test_validate_mission_reports_first_bad_item_and_jump_uses_count() -> None:
    raw = _square_raw()
    raw[3] = dataclasses.replace(raw[3], z=100.0)
    raw[5] = dataclasses.replace(raw[5], param1=9)
    r = validate_mission(raw, LIMITS, HOME)
    assert (r.result, r.seq) == (MissionResult.INVALID_PARAM7, 3)
    # a jump to the last item is fine only if the mission is long enough
    jump = RawMissionItem(0, 2, 177, param1=2, param2=0)
    assert isinstance(validate_mission([jump, RawMissionItem(1, 2, 20), RawMissionItem(2, 2, 20)], LIMITS, HOME),
                      Mission)
    assert validate_mission([jump, RawMissionItem(1, 2, 20)], LIMITS, HOME).result == MissionResult.INVALID_PARAM1


def test_raw_same_as_treats_nan_equal() -> None:
    a = RawMissionItem(0, 3, 16, param4=float("nan"))
    assert a != RawMissionItem(0, 3, 16, param4=float("nan"))  # dataclass equality: NaN != NaN
    assert a.same_as(RawMissionItem(0, 3, 16, param4=float("nan")))
    assert not a.same_as(RawMissionItem(0, 3, 16, param4=0.0))


@pytest.mark.parametrize("kwargs", [dict(max_items=0), dict(max_altitude_m=-1.0),
                                    dict(max_speed_m_s=float("nan")), dict(min_altitude_m=60.0)])
def test_invalid_limits(kwargs: dict) -> None:
    with pytest.raises(ValueError, match="MissionLimits"):
        MissionLimits(**kwargs)


def test_global_to_ned_consistency_with_items() -> None:
    # The item converter uses the same mapping as geo (no second implementation).
    lat, lon = latlon(-7.0, 2.5)
    item = check(RawMissionItem(0, MavFrame.GLOBAL, 16, x=lat, y=lon, z=HOME.altitude_amsl_m + 5.0))
    assert item.position_ned_m == pytest.approx(global_to_ned(lat, lon, HOME.altitude_amsl_m + 5.0, HOME))
