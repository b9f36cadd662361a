"""From a run's parameters to what is flown: scenario, true and nominal airframe, tuning.

The base scenario's YAML mapping is edited (duration, wind, noise, formation schedule) and
validated again by :func:`foldquad_core.scenario.scenario_from_section`, so a run is exactly
a scenario file that ``foldquad sim`` / ``foldquad run`` could fly; the mavlink runner writes
that mapping out as the run's ``scenario.yaml``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from foldquad_core.airframe import Airframe, load_airframe
from foldquad_core.config import Section
from foldquad_core.scenario import Scenario, scenario_from_section
from firmware_model.control.flight_controller import ControllerTuning
from foldquad.campaign.mismatch import true_airframe

NOISE_KEYS = ("position_m", "velocity_m_s", "attitude_rad", "rate_rad_s")


@dataclass(frozen=True)
class BuiltRun:
    """Everything a runner needs, plus the effective value of every factor (for the row)."""

    scenario: Scenario
    scenario_data: dict
    nominal_airframe: Airframe
    true_airframe: Airframe
    tuning: ControllerTuning
    seed: int
    controller_latency_ms: float
    controller_slowdown: float | None
    effective: dict[str, Any]


def wind_ned_m_s(speed_m_s: float, from_deg: float) -> tuple[float, float, float]:
    """Wind vector (NED, m/s) of a wind of ``speed_m_s`` blowing FROM ``from_deg`` (clockwise from north)."""
    a = math.radians(from_deg)
    return (round(-speed_m_s * math.cos(a), 9) + 0.0, round(-speed_m_s * math.sin(a), 9) + 0.0, 0.0)


def scenario_mapping(base: dict, params: dict) -> dict:
    """The base scenario's mapping with the run's factors applied (not yet validated)."""
    data = copy.deepcopy(base)
    if "duration_s" in params:
        data["duration_s"] = params["duration_s"]
    if "wind_speed_m_s" in params or "wind_direction_deg" in params:
        data["wind_ned_m_s"] = list(wind_ned_m_s(params.get("wind_speed_m_s", 0.0),
                                                 params.get("wind_direction_deg", 0.0)))
    if "estimate_noise_scale" in params:
        noise = dict(data.get("estimate_noise") or {})
        scale = params["estimate_noise_scale"]
        data["estimate_noise"] = {k: v * scale if isinstance(v, (int, float)) and not isinstance(v, bool) else v
                                  for k, v in noise.items()}
    if "formation_sequence" in params or "change_times_s" in params:
        old = data.get("formation_schedule") or []
        if not isinstance(old, list):
            old = []
        names = list(params.get("formation_sequence") or [c.get("formation") for c in old if isinstance(c, dict)])
        times = list(params.get("change_times_s") or [c.get("time_s") for c in old if isinstance(c, dict)])
        if len(names) != len(times):
            which = "formation_sequence" if "formation_sequence" in params else "change_times_s"
            other = "change_times_s" if which == "formation_sequence" else "formation_sequence"
            raise ValueError(f"{which} has {len(params[which])} entries but {other} "
                             f"{'(the scenario schedule) ' if other not in params else ''}has "
                             f"{len(times) if which == 'formation_sequence' else len(names)}")
        data["formation_schedule"] = [{"time_s": t, "formation": n} for t, n in zip(times, names)]
    if "faults" in params:
        data["faults"] = [dict(f) for f in params["faults"]]
    for key in ("estimator", "aiding"):          # scenario keys of the same name
        if key in params:
            data[key] = params[key]
    return data


def build_run(task: dict, runner: str) -> BuiltRun:
    """Build a run from its task dict (:meth:`RunSpec.as_task`); raises ConfigError / ValueError."""
    params = task["params"]
    data = scenario_mapping(task["scenario_data"], params)
    nominal = load_airframe()
    sec = Section(data, f"{task['scenario_file']} (run {task['index']})")
    scenario = scenario_from_section(sec, nominal.formation_names)
    if scenario.airframe != "foldquad":
        nominal = load_airframe(scenario.airframe)
        scenario = scenario_from_section(sec, nominal.formation_names)
    cog_error = tuple(params.get(f"cog_error_{axis}_m", 0.0) for axis in ("x", "y", "z"))
    true = true_airframe(nominal, params.get("mass_error", 0.0), params.get("inertia_error", 0.0),
                         cog_error)  # type: ignore[arg-type]
    tuning = ControllerTuning.load(model_mode=params.get("model_mode"), controller=params.get("controller"))
    if "ramp_time_s" in params or "ramp_profile" in params:
        tuning = dataclasses.replace(tuning, formation=dataclasses.replace(
            tuning.formation,
            transition_time_s=params.get("ramp_time_s", tuning.formation.transition_time_s),
            ramp_profile=params.get("ramp_profile", tuning.formation.ramp_profile)))
    morph = {f: params[f] for f in ("morph_preview", "morph_servo_delay_ms", "morph_schedule_lead_ms") if f in params}
    if morph:
        if tuning.controller.name != "default":
            raise ValueError(f"{', '.join(morph)}: a part of the default controller (this run flies "
                             f"{tuning.controller.name!r})")
        tuning = dataclasses.replace(tuning, controller=dataclasses.replace(
            tuning.controller, parts=dataclasses.replace(tuning.controller.parts, **morph)))
    seed = params.get("seed", scenario.seed)
    wind = scenario.wind_ned_m_s
    latency = float(params.get("controller_latency_ms", 0.0))
    slowdown = params.get("controller_slowdown")
    if runner == "mavlink" and latency > 0.0 and slowdown is not None:
        raise ValueError("controller_latency_ms and controller_slowdown are exclusive (one actuator delay)")
    effective = {
        "scenario": params["scenario"],
        "seed": int(seed),
        "duration_s": scenario.duration_s,
        "wind_speed_m_s": round(math.hypot(wind[0], wind[1]), 9),
        "wind_direction_deg": params.get("wind_direction_deg",
                                         round(math.degrees(math.atan2(-wind[1], -wind[0])) % 360.0, 6)
                                         if math.hypot(wind[0], wind[1]) > 0 else 0.0),
        "estimate_noise_scale": params.get("estimate_noise_scale", 1.0),
        "mass_error": params.get("mass_error", 0.0),
        "inertia_error": params.get("inertia_error", 0.0),
        "cog_error_x_m": cog_error[0],
        "cog_error_y_m": cog_error[1],
        "cog_error_z_m": cog_error[2],
        "formation_sequence": ",".join(c.formation for c in scenario.formation_schedule),
        "change_times_s": ",".join(f"{c.time_s:g}" for c in scenario.formation_schedule),
        "ramp_time_s": tuning.formation.transition_time_s,
        "ramp_profile": tuning.formation.ramp_profile,
        "model_mode": tuning.attitude.model_mode,
        "controller": tuning.controller.name,
        "morph_preview": tuning.controller.parts.morph_preview if tuning.controller.name == "default" else 0,
        # the configured value (acting only with the preview on), so preview on/off runs pair in the report
        "morph_servo_delay_ms": (tuning.controller.parts.morph_servo_delay_ms
                                 if tuning.controller.name == "default" else 0.0),
        "morph_schedule_lead_ms": (tuning.controller.parts.morph_schedule_lead_ms
                                   if tuning.controller.name == "default" else 0.0),
        "estimator": scenario.estimator,
        "aiding": scenario.aiding,
        "controller_latency_ms": latency,
        "controller_slowdown": slowdown,
        "faults": "; ".join(f"{f.time_s:g}s {f.fault.describe()}" for f in scenario.faults),
    }
    return BuiltRun(scenario, data, nominal, true, tuning, int(seed), latency, slowdown, effective)


__all__ = ["BuiltRun", "build_run", "scenario_mapping", "wind_ned_m_s"]
