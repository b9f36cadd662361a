"""WPL and .plan mission files: round trips, errors, example missions, MAVProxy interop."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from pymavlink import mavwp  # noqa: E402
from foldquad_core.mavlink2 import mavlink2

from foldquad_core.config import ConfigError  # noqa: E402
from foldquad.gcs.mission_files import (  # noqa: E402
    MISSIONS_DIR,
    MissionFileError,
    example_missions,
    format_plan,
    format_wpl,
    load_mission_home,
    parse_plan,
    parse_wpl,
    read_mission_file,
    write_mission_file,
)
from foldquad_core.geo import HomePosition  # noqa: E402
from firmware_model.mavlink.mission_protocol import MissionProtocol  # noqa: E402
from firmware_model.mission.settings import load_mission_settings  # noqa: E402
from firmware_model.mission.items import (  # noqa: E402
    ChangeFormation,
    ChangeSpeed,
    Land,
    LoiterTime,
    Mission,
    MissionResult,
    RawMissionItem,
    Takeoff,
    Waypoint,
    validate_mission,
)

SETTINGS = load_mission_settings()
HOME = SETTINGS.home
NAN = float("nan")
EXAMPLES = ["square_4m", "hover_formations"]


def same_items(a, b) -> bool:
    return len(a) == len(b) and all(x.same_as(y) for x, y in zip(a, b))


def sample_items() -> list[RawMissionItem]:
    """Awkward values: NaN, negatives, many digits, a DO_JUMP, LOCAL_NED, autocontinue 0."""
    return [
        RawMissionItem(0, 3, 22, current=1, x=47.397742, y=8.545594, z=2.0),
        RawMissionItem(1, 3, 16, param1=1.25, param2=0.3, param4=NAN, x=-33.8688197123456,
                       y=-151.2092955, z=12.5),
        RawMissionItem(2, 1, 16, x=4.0, y=-4.0, z=-2.0, autocontinue=0),
        RawMissionItem(3, 2, 187, param1=-1.0, param2=NAN, param3=0.5, param4=1e-9),
        RawMissionItem(4, 2, 177, param1=1.0, param2=3.0),
        RawMissionItem(5, 2, 31010, param1=3.0, param2=0.75),
        RawMissionItem(6, 3, 21),
    ]


# --------------------------------------------------------------------------------------
# round trips
# --------------------------------------------------------------------------------------
def test_wpl_round_trip_is_lossless() -> None:
    items = sample_items()
    text = format_wpl(items)
    assert text.splitlines()[0] == "QGC WPL 110"
    assert all(len(line.split("\t")) == 12 for line in text.splitlines()[1:])
    back = parse_wpl(text)
    assert same_items(back.items, items) and back.planned_home is None


def test_wpl_home_line_round_trip() -> None:
    # Mission Planner / QGC convention: line 0 is home; items and DO_JUMP targets shift by 1.
    items = sample_items()
    text = format_wpl(items, home=HOME)
    lines = text.splitlines()
    assert lines[1].split("\t")[:4] == ["0", "1", "0", "16"]
    assert lines[6].split("\t")[3:5] == ["177", "2"]  # the jump to item 1 names line 2
    back = parse_wpl(text, first_item_is_home=True)
    assert back.planned_home == HOME
    # the home line is the current one, so the first real item comes back with current 0
    assert same_items(back.items, [dataclasses.replace(items[0], current=0), *items[1:]])


def test_plan_round_trip_and_do_jump_ids() -> None:
    items = sample_items()
    text = format_plan(items, HOME)
    plan = json.loads(text)  # strict JSON: NaN is written as null
    assert plan["fileType"] == "Plan" and plan["mission"]["plannedHomePosition"] == [47.397742, 8.545594, 488.0]
    jump = plan["mission"]["items"][4]
    assert jump["command"] == 177 and jump["params"][0] == 2  # doJumpId of item 1 is 2
    assert plan["mission"]["items"][1]["params"][3] is None
    back = parse_plan(text)
    assert same_items(back.items, items) and back.planned_home == HOME


def test_plan_file_written_by_qgroundcontrol_is_read() -> None:
    # The shape QGroundControl 4.x writes (from its documentation), with a DO_JUMP whose
    # doJumpId numbering skips ids, as QGC does after edits.
    text = json.dumps({
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "vehicleType": 2, "version": 2,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [47.3977419, 8.5455938, 488.1],
            "items": [
                {"AMSLAltAboveTerrain": None, "Altitude": 2, "AltitudeMode": 1, "autoContinue": True,
                 "command": 22, "doJumpId": 1, "frame": 3,
                 "params": [0, 0, 0, None, 47.3977419, 8.5455938, 2], "type": "SimpleItem"},
                {"autoContinue": True, "command": 16, "doJumpId": 5, "frame": 3,
                 "params": [0, 0, 0, None, 47.3977779, 8.5455938, 2], "type": "SimpleItem"},
                {"autoContinue": True, "command": 177, "doJumpId": 6, "frame": 2,
                 "params": [5, 2, 0, 0, 0, 0, 0], "type": "SimpleItem"},
            ],
        },
    })
    f = parse_plan(text, "qgc.plan")
    assert f.planned_home == HomePosition(47.3977419, 8.5455938, 488.1)
    assert [it.seq for it in f.items] == [0, 1, 2] and f.items[0].current == 1
    assert f.items[2].param1 == 1.0  # doJumpId 5 → seq 1
    assert math.isnan(f.items[1].param4)


def test_read_write_by_suffix(tmp_path: Path) -> None:
    items = sample_items()
    for name in ("m.txt", "m.waypoints", "m.plan"):
        write_mission_file(tmp_path / name, items, HOME)
        assert same_items(read_mission_file(tmp_path / name).items, items)
    with pytest.raises(ValueError, match="home"):
        write_mission_file(tmp_path / "x.plan", items)


# --------------------------------------------------------------------------------------
# errors name file, line/key and field
# --------------------------------------------------------------------------------------
GOOD_LINE = "0\t1\t3\t16\t0\t0\t0\t0\t47.39\t8.54\t2\t1"


@pytest.mark.parametrize("text, key, fragment", [
    ("", "line 1", "empty file"),
    ("QGC WPL 120\n" + GOOD_LINE, "line 1", "expected header"),
    ("QGC WPL 110\n" + GOOD_LINE + "\n1\t0\t3\t16\t0\t0\t0\t47.39\t8.54\t2\t1", "line 3", "expected 12 fields"),
    ("QGC WPL 110\n" + GOOD_LINE.replace("\t0\t0\t0\t0\t", "\t0\tabc\t0\t0\t"), "line 2: PARAM2", "expected a number"),
    ("QGC WPL 110\n" + GOOD_LINE.replace("47.39", "north"), "line 2: X/LAT", "expected a number"),
    ("QGC WPL 110\n" + GOOD_LINE.replace("0\t1\t3", "1\t1\t3", 1), "line 2: INDEX", "expected 0"),
    ("QGC WPL 110\n" + GOOD_LINE.replace("0\t1\t3", "0\t2\t3", 1), "line 2: CURRENT", "0..1"),
    ("QGC WPL 110\n" + GOOD_LINE.replace("\t16\t", "\t16.5\t"), "line 2: COMMAND", "integer"),
    ("QGC WPL 110\n" + GOOD_LINE[:-1] + "x", "line 2: AUTOCONTINUE", "integer"),
])
def test_wpl_errors(text: str, key: str, fragment: str) -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_wpl(text, "bad.txt")
    assert exc.value.file == "bad.txt" and exc.value.key == key
    assert fragment in exc.value.reason
    assert isinstance(exc.value, ConfigError)  # the CLI prints it as one line, exit code 2


def test_wpl_blank_and_comment_lines_are_skipped_but_counted() -> None:
    text = "QGC WPL 110\n# a comment (mavwp writes these)\n\n" + GOOD_LINE + "\n1\t0\t2\t20\t0\t0\t0\t0\t0\t0\t0\tz\n"
    with pytest.raises(MissionFileError) as exc:
        parse_wpl(text, "c.txt")
    assert exc.value.key == "line 5: AUTOCONTINUE"  # physical line numbers
    assert len(parse_wpl(text.rsplit("\n", 2)[0] + "\n").items) == 1


def test_wpl_home_line_must_be_global() -> None:
    with pytest.raises(MissionFileError, match="home item must use frame 0"):
        parse_wpl("QGC WPL 110\n" + GOOD_LINE, "h.txt", first_item_is_home=True)


def _plan(items: list, **mission) -> str:
    return json.dumps({"fileType": "Plan", "version": 1,
                       "mission": {"version": 2, "items": items, "plannedHomePosition": [47.0, 8.0, 400.0],
                                   **mission}})


SIMPLE = {"autoContinue": True, "command": 16, "doJumpId": 1, "frame": 3,
          "params": [0, 0, 0, None, 47.0, 8.0, 2], "type": "SimpleItem"}


@pytest.mark.parametrize("text, key, fragment", [
    ('{"fileType": "Plan",\n "version": 1,,}', "line 2 column 15", "invalid JSON"),
    (json.dumps({"fileType": "Mission", "version": 1}), "fileType", '"Plan"'),
    (json.dumps({"fileType": "Plan", "version": 1, "mission": {"version": 1, "items": []}}),
     "mission.version", "version 2"),
    (_plan([SIMPLE, {"type": "ComplexItem", "complexItemType": "survey", "version": 5}]),
     "mission.items[1]", "complex items"),
    (_plan([{**SIMPLE, "params": [0, 0, 0]}]), "mission.items[0].params", "7 numbers"),
    (_plan([{**SIMPLE, "params": [0, "fast", 0, 0, 47, 8, 2]}]), "mission.items[0].params[1]", "number"),
    (_plan([{**SIMPLE, "command": "16"}]), "mission.items[0].command", "integer"),
    (_plan([SIMPLE, {**SIMPLE, "command": 177, "doJumpId": 2, "params": [9, 1, 0, 0, 0, 0, 0]}]),
     "mission.items[1].params[0]", "doJumpId 9"),
    (_plan([SIMPLE], plannedHomePosition=[91.0, 8.0, 0.0]), "mission.plannedHomePosition", "latitude"),
    (json.dumps({"fileType": "Plan", "version": 1, "geoFence": {"polygons": [{"polygon": []}]},
                 "mission": {"version": 2, "items": []}}), "geoFence.polygons", "geofences"),
    (json.dumps({"fileType": "Plan", "version": 1, "rallyPoints": {"points": [[47, 8, 10]]},
                 "mission": {"version": 2, "items": []}}), "rallyPoints.points", "rally"),
])
def test_plan_errors(text: str, key: str, fragment: str) -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_plan(text, "bad.plan")
    assert exc.value.file == "bad.plan" and exc.value.key == key, str(exc.value)
    assert fragment in exc.value.reason


def test_complex_item_error_names_its_type() -> None:
    with pytest.raises(MissionFileError) as exc:
        parse_plan(_plan([{"type": "ComplexItem", "complexItemType": "survey"}]), "s.plan")
    assert "survey" in str(exc.value) and "mission.items[0]" in str(exc.value)


def test_missing_file() -> None:
    with pytest.raises(MissionFileError, match="file not found"):
        read_mission_file("/nonexistent/m.plan")


# --------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------
def test_settings_file() -> None:
    assert HOME == HomePosition(47.397742, 8.545594, 488.0)
    assert SETTINGS.limits.max_altitude_m == 50.0 and SETTINGS.protocol.max_retries == 5


@pytest.mark.parametrize("patch, key", [
    (("max_altitude_m: 50.0", "max_alitude_m: 50.0"), "limits.max_alitude_m"),
    (("min_altitude_m: 0.0", "min_altitude_m: 80.0"), "limits.min_altitude_m"),
    (("latitude_deg: 47.397742", "latitude_deg: 95"), "home.latitude_deg"),
    (("max_retries: 5", "max_retries: 2.5"), "protocol.max_retries"),
])
def test_settings_errors_name_the_key(tmp_path: Path, patch: tuple[str, str], key: str) -> None:
    text = (MISSIONS_DIR / "settings.yaml").read_text()
    assert patch[0] in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(patch[0], patch[1]))
    with pytest.raises(ConfigError) as exc:
        load_mission_settings(bad)
    assert exc.value.key == key and exc.value.file == str(bad)


@pytest.mark.parametrize("patch, key", [
    (("latitude_deg: 47.397742", "latitude_deg: 95"), "home.latitude_deg"),
    (("longitude_deg: 8.545594", "longitude_deg: .nan"), "home.longitude_deg"),
    (("altitude_amsl_m: 488.0", "altitud_amsl_m: 488.0"), "home.altitud_amsl_m"),
])
def test_the_ground_stations_home_is_the_vehicles(tmp_path: Path, patch: tuple[str, str], key: str) -> None:
    # the client reads only the home (foldquad_core.mission_home, no firmware): the same
    # position the vehicle's settings give, and the same one-line error for a bad one
    assert load_mission_home() == SETTINGS.home
    text = (MISSIONS_DIR / "settings.yaml").read_text()
    assert patch[0] in text
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace(patch[0], patch[1]))
    with pytest.raises(ConfigError) as exc:
        load_mission_home(bad)
    assert exc.value.key == key and exc.value.file == str(bad)


# --------------------------------------------------------------------------------------
# example missions
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", EXAMPLES)
def test_example_files_are_current_and_agree(name: str) -> None:
    wpl = read_mission_file(MISSIONS_DIR / f"{name}.txt")
    plan = read_mission_file(MISSIONS_DIR / f"{name}.plan")
    generated = example_missions(HOME)[name]
    assert same_items(wpl.items, generated), "regenerate with: python -m foldquad.gcs.mission_files"
    assert same_items(plan.items, generated)
    assert plan.planned_home == HOME
    assert isinstance(validate_mission(wpl.items, SETTINGS.limits, HOME), Mission)


def _validated(name: str) -> Mission:
    m = validate_mission(read_mission_file(MISSIONS_DIR / f"{name}.plan").items, SETTINGS.limits, HOME)
    assert isinstance(m, Mission)
    return m


def test_square_mission_geometry() -> None:
    # 4 m side at 2 m above home, corners (0,0) (4,0) (4,4) (0,4); coordinates are stored
    # at 1e-7 deg, so each corner is within 6 mm (half a degE7 quantum, 5.6 mm).
    m = _validated("square_4m")
    assert isinstance(m.items[0], Takeoff) and m.items[0].down_m == -2.0
    assert isinstance(m.items[-1], Land)
    assert any(isinstance(it, ChangeSpeed) and it.speed_m_s == 1.0 for it in m.items)
    wps = [it.position_ned_m for it in m.items if isinstance(it, Waypoint)]
    corners = [(0, 0), (4, 0), (4, 4), (0, 4)]
    for c in corners:
        assert any(math.hypot(p[0] - c[0], p[1] - c[1]) < 0.006 for p in wps), c
    assert all(p[2] == -2.0 for p in wps)
    # formation changes X, H, Y, T, X; each right after a waypoint
    changes = [(k, it) for k, it in enumerate(m.items) if isinstance(it, ChangeFormation)]
    assert [it.formation_name for _, it in changes] == ["X", "H", "Y", "T", "X"]
    dist_to_corner = []
    for k, _ in changes:
        prev = next(it for it in reversed(m.items[:k]) if isinstance(it, (Waypoint, Takeoff)))
        if isinstance(prev, Waypoint):
            n, e, _ = prev.position_ned_m
            dist_to_corner.append(min(math.hypot(n - a, e - b) for a, b in corners))
    # one change happens 0.5 m before a corner (close to a turn), the others at corners
    assert sorted(round(d, 2) for d in dist_to_corner) == [0.0, 0.0, 0.0, 0.5]


def test_hover_mission_changes_formation_every_15_s() -> None:
    m = _validated("hover_formations")
    loiters = [it for it in m.items if isinstance(it, LoiterTime)]
    assert [lo.loiter_time_s for lo in loiters] == [15.0] * 4
    for lo in loiters:  # hover at [0, 0, 2] m (altitude 2 m), within the degE7 quantum
        assert lo.position_ned_m[0] == pytest.approx(0.0, abs=0.006)
        assert lo.position_ned_m[1] == pytest.approx(0.0, abs=0.006)
        assert lo.position_ned_m[2] == -2.0
    sequence = [it.formation_name if isinstance(it, ChangeFormation) else "loiter"
                for it in m.items if isinstance(it, (ChangeFormation, LoiterTime))]
    assert sequence == ["X", "loiter", "H", "loiter", "Y", "loiter", "T", "loiter"]


@pytest.mark.parametrize("name", EXAMPLES)
def test_mavproxy_loader_reads_examples_and_vehicle_accepts_them(name: str) -> None:
    # MAVProxy's `wp load` uses pymavlink's MAVWPLoader, then sends MISSION_ITEM_INT with
    # x/y = int(deg · 1e7). Replay that against the protocol: the upload must be ACCEPTED.
    loader = mavwp.MAVWPLoader(target_system=1, target_component=1)
    assert loader.load(str(MISSIONS_DIR / f"{name}.txt")) == len(example_missions(HOME)[name])
    vehicle = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=0)
    parser = mavlink2.MAVLink(None)
    proto = MissionProtocol(vehicle, home=HOME, limits=SETTINGS.limits, config=SETTINGS.protocol)

    def wire(msg):
        return parser.parse_buffer(bytearray(msg.pack(gcs)))[0]

    replies = proto.handle_message(wire(gcs.mission_count_encode(1, 1, loader.count(), 0)), 0.0)
    while replies[0].get_type() == "MISSION_REQUEST_INT":
        w = loader.wp(replies[0].seq)
        msg = gcs.mission_item_int_encode(1, 1, w.seq, w.frame, w.command, w.current, w.autocontinue,
                                          w.param1, w.param2, w.param3, w.param4, int(w.x * 1e7),
                                          int(w.y * 1e7), w.z, 0)
        replies = proto.handle_message(wire(msg), 0.0)
    assert replies[0].get_type() == "MISSION_ACK" and replies[0].type == MissionResult.ACCEPTED
    assert proto.mission.count == loader.count()
