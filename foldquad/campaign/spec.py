"""The campaign file: a base run, the factors to vary (full grid and/or seeded samples), the runner.

Read and validated with :class:`foldquad_core.config.Section`; a bad file raises
:class:`~foldquad_core.config.ConfigError` naming the file and the key before anything runs
(the CLI turns that into one line and exit code 2). :func:`load_campaign` also builds every
run's scenario once (:func:`foldquad.campaign.build.build_run`), so a factor combination that
makes an invalid flight (a formation change after the end, noise out of range) is a config
error too, naming the run and the reason.

Format (docs/campaigns.md has every factor)::

    name: smoke
    description: ...
    runner: sim                 # sim (in process, default) | mavlink (two processes per run)
    timeout_s: 300              # wall-time limit of one run
    base:                       # one value per factor (the scenario is required here or in grid)
      scenario: hover
      duration_s: 20
    grid:                       # every combination of these lists (in file order)
      seed: [1, 2]
      model_mode: [switching, lpv]
    samples:                    # `count` random draws, crossed with every grid point
      count: 10
      seed: 42                  # the draws depend on this seed only
      factors:
        wind_speed_m_s: {uniform: [0, 3]}
        seed: {integers: [0, 100000]}
        model_mode: {choice: [switching, lpv]}
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from foldquad_core.config import CONFIGS_DIR, ConfigError, Section, check_float, load_yaml, resolve_config
from foldquad.campaign.mismatch import COG_ERROR_MAX_M, INERTIA_ERROR_RANGE, MASS_ERROR_RANGE
from firmware_model.control.controllers import CONTROLLER_NAMES

RUNNERS = ("sim", "mavlink")
CAMPAIGN_KEYS = ("name", "description", "runner", "timeout_s", "base", "grid", "samples")
SAMPLE_KEYS = ("count", "seed", "factors")
DISTRIBUTIONS = ("uniform", "integers", "choice")
#: Decimals kept of a sampled float (the parameter stored in the results is the one flown).
SAMPLE_DECIMALS = 6
#: Most runs one campaign may expand to (a typo in a grid should not queue a million runs).
MAX_RUNS = 100_000


@dataclass(frozen=True)
class Factor:
    """One thing a campaign can vary.

    ``kind``: ``int``, ``float``, ``str``, ``names`` (list of formation names) or
    ``times`` (increasing list of non-negative seconds).
    """

    name: str
    kind: str
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_exclusive: bool = False
    choices: tuple[str, ...] | None = None
    runners: tuple[str, ...] = RUNNERS


FACTORS: dict[str, Factor] = {f.name: f for f in (
    Factor("scenario", "str", "scenario name in configs/scenarios or a YAML path (relative to the campaign file)"),
    Factor("seed", "int", "noise seed of the run (default: the scenario's)", lo=0, hi=2**32 - 1),
    Factor("duration_s", "float", "flight length, s (default: the scenario's)", lo=0.0, hi=36000.0,
           lo_exclusive=True),
    Factor("wind_speed_m_s", "float", "horizontal constant wind, m/s (replaces the scenario's wind)",
           lo=0.0, hi=30.0),
    Factor("wind_direction_deg", "float", "where the wind blows FROM, deg clockwise from north (0 = from "
           "north, blowing south); default 0", lo=0.0, hi=360.0),
    Factor("estimate_noise_scale", "float", "multiplies every sigma of the scenario's estimate noise",
           lo=0.0, hi=100.0),
    Factor("mass_error", "float", "true mass = (1 + e) x nominal (the controller keeps the nominal)",
           lo=MASS_ERROR_RANGE[0], hi=MASS_ERROR_RANGE[1], runners=("sim",)),
    Factor("inertia_error", "float", "true inertia = (1 + e) x nominal, all axes, every formation",
           lo=INERTIA_ERROR_RANGE[0], hi=INERTIA_ERROR_RANGE[1], runners=("sim",)),
    *(Factor(f"cog_error_{axis}_m", "float", f"true CoG = nominal CoG + e along body {axis} (FRD), m, every "
             "formation (the body's own CoG moves; the controller keeps the nominal)",
             lo=-COG_ERROR_MAX_M, hi=COG_ERROR_MAX_M, runners=("sim",)) for axis in ("x", "y", "z")),
    Factor("formation_sequence", "names", "formations of the scenario's changes, in order (replaces them)"),
    Factor("change_times_s", "times", "times of the scenario's formation changes, s (replaces them)"),
    Factor("ramp_time_s", "float", "duration of every formation change, s (configs/tuning/formation.yaml)",
           lo=0.0, hi=60.0, lo_exclusive=True, runners=("sim",)),
    Factor("ramp_profile", "str", "profile of the formation ramp", choices=("smoothstep", "linear"),
           runners=("sim",)),
    Factor("model_mode", "str", "attitude-MPC model: switching (per formation) or lpv (scheduled on the arms)",
           choices=("switching", "lpv")),
    Factor("controller", "str", "the controller that flies (firmware_model/control/controllers.py; default: "
           "configs/tuning/controller.yaml)", choices=CONTROLLER_NAMES),
    Factor("morph_preview", "int", "the default controller's morphing preview, MPC_MORPH_EN (0 off, 1 on; default: "
           "the preset's)", lo=0, hi=1, runners=("sim",)),
    Factor("morph_servo_delay_ms", "float", "the default controller's servo start after a formation command with "
           "the preview, MPC_MORPH_DLY, ms", lo=0.0, hi=500.0, runners=("sim",)),
    Factor("morph_schedule_lead_ms", "float", "the default controller's LPV schedule on the previewed arms this far "
           "ahead, MPC_MORPH_LEAD, ms (0: the measured arms)", lo=0.0, hi=400.0, runners=("sim",)),
    Factor("estimator", "str", "what the controller flies on: truth (+ the scenario's estimate noise) or the "
           "onboard EKF (docs/estimation.md)", choices=("truth", "ekf")),
    Factor("aiding", "str", "the EKF's position source (with barometer and magnetometer)", choices=("mocap", "gps")),
    Factor("controller_latency_ms", "float", "fixed delay before the plant applies each command, ms",
           lo=0.0, hi=1000.0),
    Factor("faults", "faults", "failure injections [{time_s, unit, type, instance}] (replace the scenario's "
           "faults:); [] = none. sim runner: motor and servo faults; sensor faults need the mavlink runner"),
    Factor("controller_slowdown", "float", "command delay = the controller's measured compute time x F "
           "(mavlink runner only: it depends on the wall clock)", lo=0.0, hi=1000.0, lo_exclusive=True,
           runners=("mavlink",)),
)}


def check_value(f: Factor, v: Any, file: str, key: str) -> Any:
    """Validate one value of factor ``f``; returns it normalised (float/int/str/tuple)."""
    if f.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(file, key, v, "expected an integer")
        if (f.lo is not None and v < f.lo) or (f.hi is not None and v > f.hi):
            raise ConfigError(file, key, v, f"must be in [{int(f.lo)}, {int(f.hi)}]")
        return int(v)
    if f.kind == "float":
        return check_float(v, file, key, min=f.lo, max=f.hi, min_exclusive=f.lo_exclusive)
    if f.kind == "str":
        if not isinstance(v, str) or not v:
            raise ConfigError(file, key, v, "expected a non-empty string")
        if f.choices is not None and v not in f.choices:
            raise ConfigError(file, key, v, f"must be one of {', '.join(f.choices)}")
        return v
    if f.kind == "faults":
        return _check_faults(v, file, key)
    if not isinstance(v, list) or not v:
        raise ConfigError(file, key, v, "expected a non-empty list")
    if f.kind == "names":
        for i, x in enumerate(v):
            if not isinstance(x, str) or not x:
                raise ConfigError(file, f"{key}[{i}]", x, "expected a formation name")
        return tuple(v)
    times = tuple(check_float(x, file, f"{key}[{i}]", min=0.0, max=36000.0) for i, x in enumerate(v))
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            raise ConfigError(file, f"{key}[{i}]", v[i], f"change times must increase (after {times[i - 1]})")
    return times


FAULT_KEYS = ("time_s", "unit", "type", "instance")


def _check_faults(v: Any, file: str, key: str) -> tuple:
    """A list of faults as the scenario's ``faults:`` (unit/type names of foldquad_core.faults)."""
    from foldquad_core.faults import FaultRefused, fault_from_names

    if not isinstance(v, list):
        raise ConfigError(file, key, v, "expected a list of {time_s, unit, type, instance} ([] = no faults)")
    out = []
    for i, item in enumerate(v):
        s = Section(item, file, f"{key}[{i}]")
        s.check_known(FAULT_KEYS)
        t = s.float("time_s", min=0.0, max=36000.0)
        unit, ftype, inst = s.str("unit"), s.str("type"), s.int("instance", 0, min=0, max=16)
        try:
            fault_from_names(unit, ftype, inst)
        except FaultRefused as exc:
            raise s.error(exc.field, {"unit": unit, "type": ftype, "instance": inst}[exc.field], str(exc)) from None
        out.append({"time_s": t, "unit": unit, "type": ftype, "instance": inst})
    return tuple(out)


def faults_text(faults: Any) -> str:
    """A faults value as one results cell: ``20s servo 2 stuck; 30s motor 1 off`` ('' = none)."""
    from foldquad_core.faults import fault_from_names
    return "; ".join(f"{f['time_s']:g}s {fault_from_names(f['unit'], f['type'], f['instance']).describe()}"
                     for f in faults or ())


@dataclass(frozen=True)
class Distribution:
    """How :class:`SampleSpec` draws one factor: ``uniform`` [lo, hi], ``integers`` [lo, hi]
    (both ends included) or ``choice`` among values."""

    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator, count: int) -> list:
        if self.kind == "uniform":
            return [round(float(x), SAMPLE_DECIMALS) for x in rng.uniform(self.args[0], self.args[1], count)]
        if self.kind == "integers":
            return [int(x) for x in rng.integers(self.args[0], self.args[1] + 1, count)]
        idx = rng.integers(0, len(self.args), count)
        return [self.args[int(i)] for i in idx]


@dataclass(frozen=True)
class SampleSpec:
    count: int
    seed: int
    factors: dict[str, Distribution]

    def draw(self) -> list[dict]:
        """``count`` parameter sets; factors drawn in name order from one generator."""
        rng = np.random.default_rng(self.seed)
        cols = {name: self.factors[name].draw(rng, self.count) for name in sorted(self.factors)}
        return [{name: cols[name][i] for name in self.factors} for i in range(self.count)]


@dataclass(frozen=True)
class RunSpec:
    """One run: its position in the campaign, a stable id and its parameters (set factors only).

    ``scenario_data`` is the base scenario's parsed YAML mapping, sent to the worker with
    the run so that workers need the project installed but not the campaign's files.
    """

    index: int
    run_id: str
    params: dict[str, Any]
    scenario_file: str
    scenario_data: dict = field(repr=False, compare=False, default_factory=dict)

    def as_task(self) -> dict:
        return {"index": self.index, "run_id": self.run_id, "params": dict(self.params),
                "scenario_file": self.scenario_file, "scenario_data": self.scenario_data}


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    description: str
    file: str
    runner: str
    timeout_s: float
    base: dict[str, Any]
    grid: dict[str, list]
    samples: SampleSpec | None
    runs: tuple[RunSpec, ...]

    @property
    def varied(self) -> tuple[str, ...]:
        """Factors that take more than one value across the runs, in FACTORS order."""
        out = []
        for name in FACTORS:
            vals = {json.dumps(r.params.get(name), sort_keys=True) for r in self.runs}
            if len(vals) > 1:
                out.append(name)
        return tuple(out)


def run_id(params: Mapping[str, Any], runner: str) -> str:
    """Stable id of a run: a hash of its runner and parameters (not of its place in the file)."""
    canon = json.dumps({"runner": runner, **{k: params[k] for k in sorted(params)}}, sort_keys=True,
                       separators=(",", ":"), default=list)
    return hashlib.sha1(canon.encode()).hexdigest()[:12]


def _check_runner_value(f: Factor, v: Any, runner: str, file: str, key: str) -> None:
    """Values a runner cannot fly (the factor itself is allowed)."""
    if f.name == "faults" and runner == "sim":
        from foldquad_core.faults import SENSOR_UNITS, fault_from_names
        for i, item in enumerate(v):
            if fault_from_names(item["unit"], item["type"], item["instance"]).unit in SENSOR_UNITS:
                raise ConfigError(file, f"{key}[{i}].unit", item["unit"],
                                  "sensor faults act on the SITL's HIL_SENSOR stream, which the in-process loop "
                                  "does not have: use runner: mavlink")


def _check_factor_name(sec: Section, name: Any, runner: str) -> Factor:
    if name not in FACTORS:
        raise sec.error(str(name), None, f"unknown factor (known: {', '.join(FACTORS)})")
    f = FACTORS[name]
    if runner not in f.runners:
        raise sec.error(str(name), None, f"not supported by the {runner} runner "
                        f"(only: {', '.join(f.runners)})")
    return f


def _distribution(sec: Section, name: str, f: Factor) -> Distribution:
    d = sec.section(name)
    if len(d.data) != 1:
        raise sec.error(name, dict(d.data), f"expected exactly one of {', '.join(DISTRIBUTIONS)}")
    kind = next(iter(d.data))
    d.check_known(DISTRIBUTIONS)
    args = d.raw(kind)
    key = d.key(kind)
    if kind == "choice":
        if not isinstance(args, list) or not args:
            raise ConfigError(d.file, key, args, "expected a non-empty list of values")
        vals = tuple(check_value(f, v, d.file, f"{key}[{i}]") for i, v in enumerate(args))
        return Distribution("choice", vals)
    if not isinstance(args, list) or len(args) != 2:
        raise ConfigError(d.file, key, args, "expected [low, high]")
    if kind == "integers":
        if f.kind != "int":
            raise ConfigError(d.file, key, args, f"integers draws need an integer factor ({name} is {f.kind}; "
                              "use uniform or choice)")
    elif f.kind != "float":
        raise ConfigError(d.file, key, args, f"uniform draws need a float factor ({name} is {f.kind}; use "
                          "integers or choice)")
    lo = check_value(f, args[0], d.file, f"{key}[0]")
    hi = check_value(f, args[1], d.file, f"{key}[1]")
    if hi < lo:
        raise ConfigError(d.file, f"{key}[1]", args[1], f"must be >= low ({lo})")
    return Distribution(kind, (lo, hi))


def _scenario_source(value: str, campaign_dir: Path, file: str, key: str) -> tuple[str, dict]:
    """(resolved file, parsed mapping) of a scenario factor value."""
    p = Path(value)
    if p.suffix in (".yaml", ".yml") and not p.is_absolute() and (campaign_dir / p).is_file():
        p = campaign_dir / p
    try:
        path = resolve_config(p if p.suffix in (".yaml", ".yml") else value, "scenarios")
        sec = load_yaml(path)
    except ConfigError as exc:
        raise ConfigError(file, key, value, f"bad scenario: {exc}") from None
    return str(path), dict(sec.data)


def load_campaign(path: str | Path) -> CampaignSpec:
    """Read, validate and expand a campaign file; raises :class:`ConfigError` naming the key."""
    p = Path(path)
    if not p.is_file() and p.suffix not in (".yaml", ".yml"):
        cand = CONFIGS_DIR / "campaigns" / f"{path}.yaml"
        if cand.is_file():
            p = cand
    root = load_yaml(p)
    file = root.file
    root.check_known(CAMPAIGN_KEYS)
    runner = root.str("runner", "sim", choices=RUNNERS)
    timeout_s = root.float("timeout_s", 600.0, min=0.0, max=86400.0, min_exclusive=True)
    name = root.str("name", p.stem)
    description = root.str("description", "")

    base: dict[str, Any] = {}
    bsec = root.section("base", {})
    for k in bsec.data:
        f = _check_factor_name(bsec, k, runner)
        base[f.name] = check_value(f, bsec.data[k], file, bsec.key(f.name))
        _check_runner_value(f, base[f.name], runner, file, bsec.key(f.name))

    grid: dict[str, list] = {}
    if root.has("grid"):
        gsec = root.section("grid")
        for k in gsec.data:
            f = _check_factor_name(gsec, k, runner)
            if f.name in base:
                raise gsec.error(f.name, gsec.data[k], "also set in base (set a factor in one place)")
            vals = gsec.data[k]
            if not isinstance(vals, list) or not vals:
                raise gsec.error(f.name, vals, "expected a non-empty list of values")
            grid[f.name] = [check_value(f, v, file, f"{gsec.key(f.name)}[{i}]") for i, v in enumerate(vals)]
            for i, v in enumerate(grid[f.name]):
                _check_runner_value(f, v, runner, file, f"{gsec.key(f.name)}[{i}]")

    samples = None
    if root.has("samples"):
        ssec = root.section("samples")
        ssec.check_known(SAMPLE_KEYS)
        fsec = ssec.section("factors")
        if not fsec.data:
            raise ssec.error("factors", {}, "expected at least one factor to draw")
        dists = {}
        for k in fsec.data:
            f = _check_factor_name(fsec, k, runner)
            if f.name in base or f.name in grid:
                raise fsec.error(f.name, fsec.data[k], "also set in " + ("base" if f.name in base else "grid"))
            dists[f.name] = _distribution(fsec, f.name, f)
        samples = SampleSpec(ssec.int("count", min=1, max=MAX_RUNS), ssec.int("seed", min=0), dists)

    if "scenario" not in base and "scenario" not in grid and not (samples and "scenario" in samples.factors):
        raise root.error("base", dict(bsec.data), "missing required factor scenario (in base, grid or samples)")
    n_grid = math.prod(len(v) for v in grid.values()) if grid else 1
    n_runs = n_grid * (samples.count if samples else 1)
    if n_runs > MAX_RUNS:
        raise root.error("grid", None, f"expands to {n_runs} runs (at most {MAX_RUNS})")

    draws = samples.draw() if samples else [{}]
    points = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] if grid else [{}]
    scenarios: dict[str, tuple[str, dict]] = {}
    runs = []
    ids: dict[str, int] = {}
    from foldquad.campaign.build import build_run   # the runs are built once here to validate them

    for point in points:
        for draw in draws:
            params = {**base, **point, **draw}
            params = {k: params[k] for k in FACTORS if k in params}   # one column order
            scen = params["scenario"]
            if scen not in scenarios:
                where = "base.scenario" if "scenario" in base else (
                    "grid.scenario" if "scenario" in grid else "samples.factors.scenario")
                scenarios[scen] = _scenario_source(scen, p.parent, file, where)
            sfile, sdata = scenarios[scen]
            rid = run_id(params, runner)
            if rid in ids:
                raise root.error("grid", None, f"runs {ids[rid]} and {len(runs)} have the same parameters "
                                 f"({_describe(params)}): duplicate grid values or samples")
            ids[rid] = len(runs)
            spec = RunSpec(len(runs), rid, params, sfile, sdata)
            try:
                build_run(spec.as_task(), runner)
            except (ConfigError, ValueError) as exc:
                raise ConfigError(file, f"runs[{spec.index}]", _describe(params),
                                  f"this combination is not a valid run: {exc}") from None
            runs.append(spec)
    return CampaignSpec(name, description, file, runner, timeout_s, base, grid, samples, tuple(runs))


def _describe(params: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={list(v) if isinstance(v, tuple) else v}" for k, v in params.items())


__all__ = ["FACTORS", "Factor", "CampaignSpec", "RunSpec", "SampleSpec", "load_campaign", "run_id", "RUNNERS"]
