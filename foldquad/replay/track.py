"""A flown run read back from its folder, as the arrays the replay draws (:class:`Track`).

Reads what any flight leaves (complete or cut short):

* ``sitl_log.arrows`` (+ ``fc_log.arrows``) — ``foldquad run`` and a by-hand
  ``foldquad-sitl`` + ``foldquad-fc`` flight (``runs/vehicle-<time>/``); streamed while
  flying, so a killed run reads up to its last complete batch
  (:func:`foldquad_core.flight_log.read_flight_log`), and a missing controller log leaves
  the reference and the flight mode unknown;
* else ``timeseries.csv`` — ``foldquad sim`` (in process: no flight mode, the scenario
  drives it).

The arm angles, motor thrusts, position and attitude are the SITL's *measured* (true)
ones; the reference, the controller's model (= the commanded formation) and the flight
mode are the controller's. Anything unreadable ends in one :class:`ReplayError` line.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from foldquad_core.flight_log import FlightLog, FlightLogError, read_flight_log

#: Files of a run folder (writers: foldquad_sitl/sitl_process.py, firmware_model/fc_process.py,
#: foldquad/sim/closed_loop.py; repeated as in foldquad/run/log_merge.py).
SITL_LOG_FILE = "sitl_log.arrows"
FC_LOG_FILE = "fc_log.arrows"
TIMESERIES_FILE = "timeseries.csv"
SUMMARY_FILE = "summary.json"
#: ``flight_mode`` of a flight driven by its scenario file (no commander): `foldquad sim`,
#: and the controller's log of a ``--scenario`` run — the scenario driver's
#: ``SCENARIO_FLIGHT_MODE`` (firmware_model.mission.scenario_driver; spelled here so that the
#: drawing, which the ground-station tool shares, needs nothing of the controller; a test
#: checks the two agree).
SCENARIO_MODE = "scenario"

_POSITION = ("x_m", "y_m", "z_m")
_EULER = ("roll_rad", "pitch_rad", "yaw_rad")
_MOTORS = ("motor_1_n", "motor_2_n", "motor_3_n", "motor_4_n")
_ARMS = ("arm_1_rad", "arm_2_rad", "arm_3_rad", "arm_4_rad")
_REFERENCE = ("ref_x_m", "ref_y_m", "ref_z_m")
#: Columns the replay needs from the SITL (or the merged time series).
REQUIRED = (*_POSITION, *_EULER, *_MOTORS, *_ARMS)


class ReplayError(ValueError):
    """A folder, file or option the replay cannot use (the message is one line naming it)."""


@dataclass(frozen=True)
class Track:
    """Per-sample arrays of a run, on the SITL's ticks (time ascending).

    ``position_ned_m`` is the geometric centre's (as every log of the project), NED; the
    reference is NaN where the controller logged none; ``model`` is the controller's model
    name (the commanded formation in switching mode), ``flight_mode`` its PX4 mode name
    (or ``scenario``, or ``-`` when unknown); ``armed`` 1/0, NaN unknown.
    """

    folder: Path
    source: str
    t_s: np.ndarray
    position_ned_m: np.ndarray
    euler_rad: np.ndarray
    motor_thrust_n: np.ndarray
    arm_angle_rad: np.ndarray
    reference_ned_m: np.ndarray
    model: np.ndarray
    flight_mode: np.ndarray
    armed: np.ndarray
    notes: tuple[str, ...] = field(default=())

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size else 0.0

    def sample_at(self, t_s: float) -> int:
        """Index of the last sample at or before ``t_s`` (the first one before the start)."""
        return max(0, int(np.searchsorted(self.t_s, t_s, side="right")) - 1)

    def window(self, t_from_s: float, t_to_s: float) -> "Track":
        """The samples with ``t_from_s <= t <= t_to_s``."""
        k = (self.t_s >= t_from_s) & (self.t_s <= t_to_s)
        cut = {name: getattr(self, name)[k] for name in
               ("t_s", "position_ned_m", "euler_rad", "motor_thrust_n", "arm_angle_rad", "reference_ned_m",
                "model", "flight_mode", "armed")}
        return Track(self.folder, self.source, notes=self.notes, **cut)


def load_track(folder: str | Path) -> Track:
    """The run in ``folder``: its streamed logs when there are, else its ``timeseries.csv``."""
    d = Path(folder)
    if not d.is_dir():
        raise ReplayError(f"{d}: no such folder")
    if (d / SITL_LOG_FILE).exists():
        return _from_logs(d)
    if (d / TIMESERIES_FILE).exists():
        return _from_timeseries(d)
    raise ReplayError(f"{d}: no flight log in it (neither {SITL_LOG_FILE} nor {TIMESERIES_FILE})")


def _read(path: Path) -> FlightLog:
    try:
        return read_flight_log(path)
    except FlightLogError as exc:
        raise ReplayError(str(exc)) from None


def _stack(cols: dict, names: tuple[str, ...], n: int) -> np.ndarray:
    return np.stack([np.asarray(cols[c], dtype=float)[:n] for c in names], axis=1)


def _finite_rows(track_cols: dict[str, np.ndarray], path: Path) -> np.ndarray:
    """Rows whose pose, motors and arms are all finite (a diverged or half-written row is
    left out); none at all is an error."""
    good = np.ones(track_cols["t_s"].size, dtype=bool)
    for name in ("t_s", "position_ned_m", "euler_rad", "motor_thrust_n", "arm_angle_rad"):
        v = track_cols[name]
        good &= np.all(np.isfinite(v.reshape(v.shape[0], -1)), axis=1)
    if not good.any():
        raise ReplayError(f"{path}: no row with a finite position, attitude, motors and arms")
    return good


def _from_logs(d: Path) -> Track:
    sitl_path = d / SITL_LOG_FILE
    sitl = _read(sitl_path)
    notes = []
    if sitl.truncated:
        notes.append(f"{SITL_LOG_FILE}: {sitl.problem}")
    missing = [c for c in ("t_us", *REQUIRED) if c not in sitl.columns]
    if missing:
        raise ReplayError(f"{sitl_path}: not a SITL log, it lacks the column {missing[0]}")
    n = sitl.rows
    if n == 0:
        raise ReplayError(f"{sitl_path}: holds no rows (the SITL stopped before its first flush)")
    tick_us = sitl.metadata.get("tick_us")
    if not isinstance(tick_us, (int, float)) or not tick_us > 0:
        raise ReplayError(f"{sitl_path}: metadata tick_us: expected a positive number (got {tick_us!r})")
    t_us = np.asarray(sitl.columns["t_us"], dtype=float)
    cols = {"t_s": t_us * 1e-6, "position_ned_m": _stack(sitl.columns, _POSITION, n),
            "euler_rad": _stack(sitl.columns, _EULER, n), "motor_thrust_n": _stack(sitl.columns, _MOTORS, n),
            "arm_angle_rad": _stack(sitl.columns, _ARMS, n)}
    ref = np.full((n, 3), np.nan)
    model = np.full(n, "-", dtype=object)
    mode = np.full(n, "-", dtype=object)
    armed = np.full(n, np.nan)
    fc_path = d / FC_LOG_FILE
    if fc_path.exists():
        try:
            fc = read_flight_log(fc_path)
        except FlightLogError as exc:
            fc = None
            notes.append(f"{FC_LOG_FILE}: unreadable ({exc}): no reference, formation target or flight mode")
        if fc is not None:
            if fc.truncated:
                notes.append(f"{FC_LOG_FILE}: {fc.problem}")
            if "t_us" in fc.columns and fc.rows:
                # each controller row to the SITL tick it answered (as foldquad/run/log_merge.py)
                tick = np.round(np.asarray(fc.columns["t_us"], dtype=float) / float(tick_us))
                sitl_tick = np.round(t_us / float(tick_us))
                k = np.searchsorted(sitl_tick, tick)
                ok = (k < n) & (np.take(sitl_tick, np.minimum(k, n - 1)) == tick)
                rows, at = np.flatnonzero(ok), k[ok]
                if all(c in fc.columns for c in _REFERENCE):
                    ref[at] = _stack(fc.columns, _REFERENCE, fc.rows)[rows]
                for name, target in (("model", model), ("flight_mode", mode)):
                    if name in fc.columns:
                        target[at] = fc.columns[name][rows]
                if "armed" in fc.columns:
                    armed[at] = np.asarray(fc.columns["armed"], dtype=float)[rows]
                # a tick the controller did not log (realtime) keeps the last known label
                for target in (model, mode):
                    _carry_forward(target)
                armed = _carry_forward_float(armed)
    else:
        notes.append(f"{FC_LOG_FILE}: missing: no reference, formation target or flight mode")
    cols |= {"reference_ned_m": ref, "model": model, "flight_mode": mode, "armed": armed}
    good = _finite_rows(cols, sitl_path)
    source = SITL_LOG_FILE + (f" + {FC_LOG_FILE}" if fc_path.exists() else "")
    return Track(d, source, notes=tuple(notes), **{k: v[good] for k, v in cols.items()})


def _carry_forward(labels: np.ndarray) -> None:
    last = "-"
    for i, v in enumerate(labels):
        if v in (None, "-", ""):
            labels[i] = last
        else:
            last = v


def _carry_forward_float(v: np.ndarray) -> np.ndarray:
    out = v.copy()
    last = math.nan
    for i, x in enumerate(out):
        if math.isfinite(x):
            last = x
        else:
            out[i] = last
    return out


def _from_timeseries(d: Path) -> Track:
    path = d / TIMESERIES_FILE
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if not header:
                raise ReplayError(f"{path}: empty (no header line)")
            need = ("t_s", *REQUIRED)
            missing = [c for c in need if c not in header]
            if missing:
                raise ReplayError(f"{path}: not a foldquad time series, it lacks the column {missing[0]}")
            idx = {c: header.index(c) for c in header}
            numeric = [c for c in (*need, *_REFERENCE) if c in idx]
            values: list[list[float]] = []
            labels: list[str] = []
            for line_no, row in enumerate(reader, start=2):
                if len(row) != len(header):
                    raise ReplayError(f"{path}: line {line_no}: {len(row)} fields, the header has {len(header)}")
                try:
                    values.append([float(row[idx[c]]) for c in numeric])
                except ValueError:
                    raise ReplayError(f"{path}: line {line_no}: a field that is not a number") from None
                labels.append(row[idx["formation"]] if "formation" in idx else "-")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReplayError(f"{path}: unreadable ({exc})") from None
    if not values:
        raise ReplayError(f"{path}: holds no rows")
    a = np.asarray(values, dtype=float)
    col = {c: a[:, i] for i, c in enumerate(numeric)}
    n = a.shape[0]
    ref = _stack(col, _REFERENCE, n) if all(c in col for c in _REFERENCE) else np.full((n, 3), np.nan)
    mode = SCENARIO_MODE
    try:
        summary = json.loads((d / SUMMARY_FILE).read_text())
        if summary.get("mode") not in (None, "in-process"):
            mode = "-"    # a merged MAVLink run without its logs: the flight mode is not in the CSV
    except (OSError, ValueError):
        pass
    cols = {"t_s": col["t_s"], "position_ned_m": _stack(col, _POSITION, n), "euler_rad": _stack(col, _EULER, n),
            "motor_thrust_n": _stack(col, _MOTORS, n), "arm_angle_rad": _stack(col, _ARMS, n),
            "reference_ned_m": ref, "model": np.array(labels, dtype=object),
            "flight_mode": np.full(n, mode, dtype=object), "armed": np.full(n, np.nan)}
    good = _finite_rows(cols, path)
    return Track(d, TIMESERIES_FILE, **{k: v[good] for k, v in cols.items()})


__all__ = ["FC_LOG_FILE", "REQUIRED", "SCENARIO_MODE", "SITL_LOG_FILE", "TIMESERIES_FILE", "ReplayError", "Track",
           "load_track"]
