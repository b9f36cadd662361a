"""Mission files: QGC WPL 110 text files and QGroundControl ``.plan`` JSON files.

Both formats are read into, and written from, the wire form
(:class:`~foldquad_core.mission_wire.RawMissionItem`, x/y in degrees for global
frames), so a file can be uploaded item by item, and the vehicle validates it
(``firmware_model.mission.items.validate_mission``) exactly like a mission received
over MAVLink. Errors raise :class:`MissionFileError` (a :class:`ConfigError`) naming the
file, the line or JSON key, the field and the bad value.

QGC WPL 110 (MAVProxy ``wp load``/``wp save``, pymavlink ``mavwp``)
    Header ``QGC WPL 110``, then one item per line, 12 tab-separated fields:
    INDEX CURRENT FRAME COMMAND PARAM1 PARAM2 PARAM3 PARAM4 X/LAT Y/LON Z/ALT
    AUTOCONTINUE. MAVProxy uploads every line as an item, so the files written here for
    a PX4-style vehicle have **no home line**: item 0 is the first real item. Mission
    Planner and QGroundControl treat line 0 of a WPL 110 file as the home position
    (ArduPilot convention); read such files with ``first_item_is_home=True`` (DO_JUMP
    targets are shifted down by one) and write them with ``home=...``. Use the
    ``.plan`` file with QGroundControl.

QGroundControl ``.plan`` (``fileType`` "Plan", ``version`` 1, mission ``version`` 2)
    ``mission.items[]`` of ``SimpleItem`` (``command``, ``frame``, ``params[7]`` with
    ``null`` for NaN, ``autoContinue``, ``doJumpId``) and ``plannedHomePosition``
    [lat, lon, alt AMSL]. QGC numbers items by ``doJumpId`` (home is 0, so the first
    item is 1) and DO_JUMP's param1 names a ``doJumpId``: it is converted to and from
    the 0-based seq the vehicle uses, as QGC does on upload. Complex items (survey,
    corridor scan, structure scan, fixed-wing landing), geofences and rally points are
    not supported and give an error naming the item.

:func:`load_mission_home` (:mod:`foldquad_core.mission_home`) reads the home position of
``configs/missions/settings.yaml``, the vehicle's NED origin, which files are written about.
:func:`example_missions` builds the example missions
stored in ``configs/missions/``; ``python -m foldquad.gcs.mission_files`` rewrites them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from foldquad_core.config import CONFIGS_DIR, ConfigError
from foldquad_core.geo import HomePosition, ned_to_global
from foldquad_core.mission_home import load_mission_home  # noqa: F401 (part of this module's API)
from foldquad_core.mission_wire import MavCmd, MavFrame, RawMissionItem

WPL_HEADER = "QGC WPL 110"
WPL_FIELDS = ("INDEX", "CURRENT", "FRAME", "COMMAND", "PARAM1", "PARAM2", "PARAM3", "PARAM4",
              "X/LAT", "Y/LON", "Z/ALT", "AUTOCONTINUE")
#: QGroundControl firmwareType / vehicleType written into .plan files (PX4, quadrotor).
PLAN_FIRMWARE_TYPE_PX4 = 12
PLAN_VEHICLE_TYPE_QUADROTOR = 2
#: QGroundControl AltitudeMode values (QGroundControlQmlGlobal::AltMode).
_QGC_ALT_MODE = {int(MavFrame.GLOBAL_RELATIVE_ALT): 1, int(MavFrame.GLOBAL): 2}

MISSIONS_DIR = CONFIGS_DIR / "missions"


class MissionFileError(ConfigError):
    """A mission file cannot be read: names the file, line/key, field and bad value."""


@dataclass(frozen=True)
class MissionFile:
    """Contents of a mission file.

    Attributes
    ----------
    items : tuple of RawMissionItem
        Mission items, ``items[i].seq == i``, in vehicle numbering (no home item).
    planned_home : HomePosition or None
        The home the file was planned about, if it records one.
    """

    items: tuple[RawMissionItem, ...]
    planned_home: HomePosition | None = None


# --------------------------------------------------------------------------------------
# WPL
# --------------------------------------------------------------------------------------
def _wpl_int(tok: str, file: str, line_no: int, field: str, lo: int, hi: int) -> int:
    try:
        f = float(tok)
    except ValueError:
        raise MissionFileError(file, f"line {line_no}: {field}", tok, "expected an integer") from None
    if not math.isfinite(f) or f != math.floor(f) or not lo <= f <= hi:
        raise MissionFileError(file, f"line {line_no}: {field}", tok, f"expected an integer in {lo}..{hi}")
    return int(f)


def _wpl_float(tok: str, file: str, line_no: int, field: str) -> float:
    try:
        return float(tok)  # "nan" is valid: MAVLink uses NaN for "unset"
    except ValueError:
        raise MissionFileError(file, f"line {line_no}: {field}", tok, "expected a number") from None


def _home_from_item(item: RawMissionItem, file: str, where: str) -> HomePosition:
    if item.frame not in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
        raise MissionFileError(file, where, item.frame,
                               "the home item must use frame 0 (GLOBAL, altitude AMSL)")
    try:
        return HomePosition(item.x, item.y, item.z)
    except ValueError as exc:
        raise MissionFileError(file, where, (item.x, item.y, item.z), str(exc)) from None


def _renumber_without_home(items: Sequence[RawMissionItem], file: str) -> tuple[RawMissionItem, ...]:
    out = []
    for it in items[1:]:
        it = replace(it, seq=it.seq - 1)
        if it.command == MavCmd.DO_JUMP:
            if it.param1 < 1.0:  # NaN compares False: left for the validator to reject
                raise MissionFileError(file, f"item {it.seq + 1}: PARAM1", it.param1,
                                       "DO_JUMP targets the home item")
            it = replace(it, param1=it.param1 - 1.0)
        out.append(it)
    return tuple(out)


def parse_wpl(text: str, file: str = "<string>", *, first_item_is_home: bool = False) -> MissionFile:
    """Parse QGC WPL 110 text.

    Parameters
    ----------
    text : str
        File contents.
    file : str
        Name used in error messages.
    first_item_is_home : bool
        Line 0 holds the home position (Mission Planner / QGroundControl convention):
        return it as ``planned_home`` and renumber the other items from 0.

    Returns
    -------
    MissionFile
    """
    lines = text.splitlines()
    header_idx = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if header_idx is None:
        raise MissionFileError(file, "line 1", "", f"empty file (expected header {WPL_HEADER!r})")
    header = lines[header_idx].strip()
    if header != WPL_HEADER:
        raise MissionFileError(file, f"line {header_idx + 1}", header, f"expected header {WPL_HEADER!r}")
    items: list[RawMissionItem] = []
    for i in range(header_idx + 1, len(lines)):
        line_no = i + 1
        stripped = lines[i].strip()
        if not stripped or stripped.startswith("#"):  # mavwp writes '#' comment lines
            continue
        tok = stripped.split()
        if len(tok) != len(WPL_FIELDS):
            raise MissionFileError(file, f"line {line_no}", stripped,
                                   f"expected {len(WPL_FIELDS)} fields ({' '.join(WPL_FIELDS)}), got {len(tok)}")
        index = _wpl_int(tok[0], file, line_no, "INDEX", 0, 65535)
        if index != len(items):
            raise MissionFileError(file, f"line {line_no}: INDEX", tok[0], f"expected {len(items)} (items are numbered 0, 1, 2, ...)")
        fl = [_wpl_float(tok[k], file, line_no, WPL_FIELDS[k]) for k in range(4, 11)]
        items.append(RawMissionItem(
            seq=index,
            current=_wpl_int(tok[1], file, line_no, "CURRENT", 0, 1),
            frame=_wpl_int(tok[2], file, line_no, "FRAME", 0, 255),
            command=_wpl_int(tok[3], file, line_no, "COMMAND", 0, 65535),
            param1=fl[0], param2=fl[1], param3=fl[2], param4=fl[3], x=fl[4], y=fl[5], z=fl[6],
            autocontinue=_wpl_int(tok[11], file, line_no, "AUTOCONTINUE", 0, 1)))
    if not first_item_is_home:
        return MissionFile(items=tuple(items))
    if not items:
        raise MissionFileError(file, "line 2", "", "first_item_is_home: the file has no home line")
    home = _home_from_item(items[0], file, f"line {header_idx + 2} (home)")
    return MissionFile(items=_renumber_without_home(items, file), planned_home=home)


def _fmt(v: float) -> str:
    # repr is the shortest string that reads back to the same float64 (lossless files)
    v = float(v)
    if math.isnan(v):
        return "nan"
    if v == math.floor(v) and abs(v) < 1e15:
        return repr(v).removesuffix(".0") if v != 0.0 else "0"
    return repr(v)


def _wpl_line(it: RawMissionItem) -> str:
    return "\t".join([str(it.seq), str(it.current), str(it.frame), str(it.command),
                      *(_fmt(v) for v in it.params()), str(it.autocontinue)])


def format_wpl(items: Sequence[RawMissionItem], *, home: HomePosition | None = None) -> str:
    """Format items as QGC WPL 110 text (tab-separated, lossless float64 values).

    Parameters
    ----------
    items : sequence of RawMissionItem
        Mission items in vehicle numbering.
    home : HomePosition, optional
        Write it as line 0 (Mission Planner / QGroundControl convention), shifting the
        items and DO_JUMP targets up by one. Leave it out for MAVProxy + PX4-style
        vehicles, which upload every line.
    """
    lines = [WPL_HEADER]
    shift = 0
    if home is not None:
        lines.append(_wpl_line(RawMissionItem(
            seq=0, frame=MavFrame.GLOBAL, command=MavCmd.NAV_WAYPOINT, current=1, autocontinue=1,
            x=home.latitude_deg, y=home.longitude_deg, z=home.altitude_amsl_m)))
        shift = 1
    for it in items:
        if shift:
            it = replace(it, seq=it.seq + 1, current=0,
                         param1=it.param1 + 1.0 if it.command == MavCmd.DO_JUMP else it.param1)
        lines.append(_wpl_line(it))
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------
# .plan
# --------------------------------------------------------------------------------------
def _plan_error(file: str, key: str, value: Any, reason: str) -> MissionFileError:
    return MissionFileError(file, key, value, reason)


def _json_number(v: Any, file: str, key: str, *, allow_null: bool) -> float:
    if v is None and allow_null:
        return math.nan  # QGroundControl writes NaN as null
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _plan_error(file, key, v, "expected a number" + (" or null" if allow_null else ""))
    return float(v)


def _json_int(v: Any, file: str, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _plan_error(file, key, v, "expected an integer")
    return v


def _check_empty_geometry(root: dict, file: str) -> None:
    fence = root.get("geoFence", {})
    if isinstance(fence, dict):
        for k in ("polygons", "circles", "polygon"):
            if fence.get(k):
                raise _plan_error(file, f"geoFence.{k}", f"{len(fence[k])} entries",
                                  "geofences are not supported by this vehicle; remove them")
    rally = root.get("rallyPoints", {})
    if isinstance(rally, dict) and rally.get("points"):
        raise _plan_error(file, "rallyPoints.points", f"{len(rally['points'])} entries",
                          "rally points are not supported by this vehicle; remove them")


def parse_plan(text: str, file: str = "<string>") -> MissionFile:
    """Parse a QGroundControl ``.plan`` file (mission items and planned home).

    Parameters
    ----------
    text : str
        File contents (JSON).
    file : str
        Name used in error messages.

    Returns
    -------
    MissionFile
    """
    try:
        root = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _plan_error(file, f"line {exc.lineno} column {exc.colno}", exc.doc[exc.pos:exc.pos + 20],
                          f"invalid JSON: {exc.msg}") from None
    if not isinstance(root, dict):
        raise _plan_error(file, "<root>", type(root).__name__, "expected a JSON object")
    if root.get("fileType") != "Plan":
        raise _plan_error(file, "fileType", root.get("fileType"), 'expected "Plan"')
    if root.get("version") != 1:
        raise _plan_error(file, "version", root.get("version"), "expected plan file version 1")
    _check_empty_geometry(root, file)
    mission = root.get("mission")
    if not isinstance(mission, dict):
        raise _plan_error(file, "mission", mission, "expected an object")
    if mission.get("version") != 2:
        raise _plan_error(file, "mission.version", mission.get("version"),
                          "expected mission version 2 (QGroundControl 3.2 and later)")
    home = None
    if "plannedHomePosition" in mission:
        ph = mission["plannedHomePosition"]
        if not isinstance(ph, list) or len(ph) != 3:
            raise _plan_error(file, "mission.plannedHomePosition", ph, "expected [lat, lon, alt]")
        vals = [_json_number(v, file, f"mission.plannedHomePosition[{k}]", allow_null=False)
                for k, v in enumerate(ph)]
        try:
            home = HomePosition(*vals)
        except ValueError as exc:
            raise _plan_error(file, "mission.plannedHomePosition", ph, str(exc)) from None
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise _plan_error(file, "mission.items", raw_items, "expected a list")
    items: list[RawMissionItem] = []
    jump_ids: dict[int, int] = {}
    for i, it in enumerate(raw_items):
        key = f"mission.items[{i}]"
        if not isinstance(it, dict):
            raise _plan_error(file, key, it, "expected an object")
        kind = it.get("type")
        if kind == "ComplexItem":
            raise _plan_error(file, key, it.get("complexItemType"),
                              "complex items (survey, corridor scan, structure scan, landing "
                              "pattern) are not supported; convert them to simple waypoints in "
                              "QGroundControl or remove them")
        if kind != "SimpleItem":
            raise _plan_error(file, f"{key}.type", kind, 'expected "SimpleItem"')
        params = it.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise _plan_error(file, f"{key}.params", params, "expected a list of 7 numbers/nulls")
        p = [_json_number(v, file, f"{key}.params[{k}]", allow_null=True) for k, v in enumerate(params)]
        auto = it.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise _plan_error(file, f"{key}.autoContinue", auto, "expected true or false")
        command = _json_int(it.get("command"), file, f"{key}.command")
        frame = _json_int(it.get("frame"), file, f"{key}.frame")
        seq = len(items)
        jump_id = _json_int(it.get("doJumpId", seq + 1), file, f"{key}.doJumpId")
        jump_ids[jump_id] = seq
        items.append(RawMissionItem(seq=seq, frame=frame, command=command, current=int(seq == 0),
                                    autocontinue=int(auto), param1=p[0], param2=p[1], param3=p[2],
                                    param4=p[3], x=p[4], y=p[5], z=p[6]))
    for i, it in enumerate(items):
        if it.command == MavCmd.DO_JUMP:
            target = it.param1
            if math.isnan(target) or target != math.floor(target) or int(target) not in jump_ids:
                raise _plan_error(file, f"mission.items[{i}].params[0]", target,
                                  f"DO_JUMP names doJumpId {target}, which no item has")
            items[i] = replace(it, param1=float(jump_ids[int(target)]))
    return MissionFile(items=tuple(items), planned_home=home)


def format_plan(items: Sequence[RawMissionItem], home: HomePosition, *,
                hover_speed_m_s: float = 1.0) -> str:
    """Format items as a QGroundControl ``.plan`` file.

    Parameters
    ----------
    items : sequence of RawMissionItem
        Mission items in vehicle numbering.
    home : HomePosition
        Written as ``plannedHomePosition``.
    hover_speed_m_s : float
        QGC's planning speed for multicopters (only used for its time estimates).
    """
    def num(v: float) -> float | int | None:
        v = float(v)
        if math.isnan(v):
            return None
        return int(v) if v == math.floor(v) and abs(v) < 1e15 else v

    out_items = []
    for it in items:
        params = [num(v) for v in it.params()]
        if it.command == MavCmd.DO_JUMP and params[0] is not None:
            params[0] = int(it.param1) + 1  # DO_JUMP names a doJumpId (seq + 1)
        entry: dict[str, Any] = {}
        if it.frame in _QGC_ALT_MODE:
            entry.update({"AMSLAltAboveTerrain": None, "Altitude": num(it.z),
                          "AltitudeMode": _QGC_ALT_MODE[it.frame]})
        entry.update({"autoContinue": bool(it.autocontinue), "command": int(it.command),
                      "doJumpId": it.seq + 1, "frame": int(it.frame), "params": params,
                      "type": "SimpleItem"})
        out_items.append(entry)
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "foldquad",
        "mission": {
            "cruiseSpeed": 15,
            "firmwareType": PLAN_FIRMWARE_TYPE_PX4,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": hover_speed_m_s,
            "items": out_items,
            "plannedHomePosition": [home.latitude_deg, home.longitude_deg, home.altitude_amsl_m],
            "vehicleType": PLAN_VEHICLE_TYPE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
    return json.dumps(plan, indent=4, allow_nan=False) + "\n"


# --------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------
def read_mission_file(path: str | Path, *, first_item_is_home: bool = False) -> MissionFile:
    """Read a ``.plan`` (JSON) or WPL file (any other suffix, e.g. ``.txt``, ``.waypoints``).

    Raises
    ------
    MissionFileError
        Missing file, bad syntax or unsupported content, naming file, line/key and field.
    """
    p = Path(path)
    if not p.is_file():
        raise MissionFileError(str(p), "<file>", str(p), "file not found")
    text = p.read_text(encoding="utf-8")
    if p.suffix == ".plan":
        return parse_plan(text, str(p))
    return parse_wpl(text, str(p), first_item_is_home=first_item_is_home)


def write_mission_file(path: str | Path, items: Sequence[RawMissionItem], home: HomePosition | None = None,
                       *, wpl_home_line: bool = False) -> None:
    """Write a ``.plan`` (needs ``home``) or WPL file (any other suffix).

    ``wpl_home_line`` writes ``home`` as WPL line 0 (see :func:`format_wpl`).
    """
    p = Path(path)
    if p.suffix == ".plan":
        if home is None:
            raise ValueError(f"{p}: a .plan file needs a home position")
        p.write_text(format_plan(items, home), encoding="utf-8")
    else:
        p.write_text(format_wpl(items, home=home if wpl_home_line else None), encoding="utf-8")


# --------------------------------------------------------------------------------------
# example missions
# --------------------------------------------------------------------------------------
def _rel_item(seq: int, command: int, north_m: float, east_m: float, altitude_m: float,
              home: HomePosition, **params: float) -> RawMissionItem:
    lat, lon, _ = ned_to_global(north_m, east_m, 0.0, home)
    return RawMissionItem(seq=seq, frame=MavFrame.GLOBAL_RELATIVE_ALT, command=command,
                          x=round(lat, 7), y=round(lon, 7), z=altitude_m, **params)


def _formation(seq: int, index: int) -> RawMissionItem:
    return RawMissionItem(seq=seq, frame=MavFrame.MISSION, command=MavCmd.USER_1, param1=float(index))


def example_missions(home: HomePosition, formation_names: Sequence[str] = ("X", "H", "Y", "T")
                     ) -> dict[str, list[RawMissionItem]]:
    """The example missions of ``configs/missions/`` (GLOBAL_RELATIVE_ALT about ``home``).

    ``square_4m``: the paper's square, 4 m side at 2 m above home, corners (N, E) =
    (0, 0) → (4, 0) → (4, 4) → (0, 4) → (0, 0) at 1 m/s, cycling X → H → Y → T → X with
    one formation change at each corner except that the change to T happens 0.5 m
    before the (0, 4) corner (a change close to a turn), then landing at home.

    ``hover_formations``: hover at 2 m above home and change formation every 15 s
    (X, H, Y, T: take-off, formation X, waypoint, then loiter 15 s / change formation
    four times), then land.

    Coordinates are rounded to 1e-7 deg (what MISSION_ITEM_INT carries), so the files
    upload exactly. Waypoint yaw (param4) is NaN ("keep heading"); positions x/y are
    never NaN because MAVProxy converts them to integers.
    """
    idx = {name: i for i, name in enumerate(formation_names)}
    alt = 2.0
    nan = math.nan
    sq: list[RawMissionItem] = []

    def add(item: RawMissionItem) -> None:
        sq.append(replace(item, seq=len(sq)))

    add(replace(_rel_item(0, MavCmd.NAV_TAKEOFF, 0.0, 0.0, alt, home), current=1))
    add(RawMissionItem(seq=0, frame=MavFrame.MISSION, command=MavCmd.DO_CHANGE_SPEED, param1=1.0,
                       param2=1.0, param3=-1.0))
    add(_formation(0, idx["X"]))
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 0.0, 0.0, alt, home, param1=2.0, param4=nan))
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 4.0, 0.0, alt, home, param4=nan))
    add(_formation(0, idx["H"]))
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 4.0, 4.0, alt, home, param4=nan))
    add(_formation(0, idx["Y"]))
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 0.5, 4.0, alt, home, param4=nan))
    add(_formation(0, idx["T"]))  # 0.5 m before the corner: the change close to a turn
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 0.0, 4.0, alt, home, param4=nan))
    add(_rel_item(0, MavCmd.NAV_WAYPOINT, 0.0, 0.0, alt, home, param1=2.0, param4=nan))
    add(_formation(0, idx["X"]))
    add(RawMissionItem(seq=0, frame=MavFrame.GLOBAL_RELATIVE_ALT, command=MavCmd.NAV_LAND))

    hv: list[RawMissionItem] = []

    def addh(item: RawMissionItem) -> None:
        hv.append(replace(item, seq=len(hv)))

    addh(replace(_rel_item(0, MavCmd.NAV_TAKEOFF, 0.0, 0.0, alt, home), current=1))
    addh(_formation(0, idx["X"]))
    addh(_rel_item(0, MavCmd.NAV_WAYPOINT, 0.0, 0.0, alt, home, param4=nan))
    for k, name in enumerate(("H", "Y", "T")):
        addh(_rel_item(0, MavCmd.NAV_LOITER_TIME, 0.0, 0.0, alt, home, param1=15.0))
        addh(_formation(0, idx[name]))
    addh(_rel_item(0, MavCmd.NAV_LOITER_TIME, 0.0, 0.0, alt, home, param1=15.0))
    addh(RawMissionItem(seq=0, frame=MavFrame.GLOBAL_RELATIVE_ALT, command=MavCmd.NAV_LAND))
    return {"square_4m": sq, "hover_formations": hv}


def write_example_missions(folder: Path = MISSIONS_DIR) -> list[Path]:
    """(Re)write the example missions as ``.txt`` (WPL) and ``.plan`` in ``folder``."""
    home = load_mission_home()
    written = []
    for name, items in example_missions(home).items():
        for suffix in (".txt", ".plan"):
            path = folder / f"{name}{suffix}"
            write_mission_file(path, items, home)
            written.append(path)
    return written


if __name__ == "__main__":
    for written_path in write_example_missions():
        print(written_path)
