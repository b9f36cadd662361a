"""One declaration per tunable: config file, dataclass, command line and PARAM_SET agree."""

from __future__ import annotations

import argparse
import dataclasses
import math

import pytest

from foldquad_core.config import ConfigError, Section
from foldquad_core.tunables import (Param, arg_type, config_keys, param_bindings, read_section, tunable,
                                    validate)


@dataclasses.dataclass(frozen=True)
class _Demo:
    """A settings class declared the way the module docstring says."""

    gain: float = tunable(2.0, unit="1/s", min=0.5, max=10.0, description="a gain", param="DEMO_GAIN")
    limit_rad: float = tunable(math.radians(10.0), unit="deg", degrees=True, min=1.0, max=45.0,
                               description="a limit", param="DEMO_LIMIT")
    weights: tuple[float, ...] = tunable((1.0, 2.0, 3.0), unit="", length=3, min=0.0, max=100.0,
                                         description="weights",
                                         param=(Param("DEMO_W_XY", (0, 1)), Param("DEMO_W_Z", (2,))))
    steps: int = tunable(5, unit="", min=1, max=50, description="steps", param="DEMO_STEPS")
    mode: str = tunable("a", unit="", choices=("a", "b"), description="mode")
    flag: bool = tunable(True, unit="", description="flag")

    def __post_init__(self) -> None:
        validate(self)


def test_yaml_keys_defaults_and_degrees():
    assert config_keys(_Demo) == ("gain", "limit_deg", "weights", "steps", "mode", "flag")
    v = read_section(_Demo, Section({"limit_deg": 20.0, "weights": [4, 5, 6]}, "f.yaml"))
    d = _Demo(**v)
    assert d.limit_rad == math.radians(20.0) and d.weights == (4.0, 5.0, 6.0) and d.gain == 2.0


@pytest.mark.parametrize("data, key, why", [
    ({"gain": 0.1}, "gain", "must be >= 0.5"),
    ({"gain": ".nan"}, "gain", "expected a number"),
    ({"limit_deg": 50.0}, "limit_deg", "must be <= 45"),
    ({"weights": [1.0, -1.0, 2.0]}, "weights[1]", "must be >= 0"),
    ({"weights": [1.0, 2.0]}, "weights", "expected 3 values"),
    ({"steps": 2.5}, "steps", "expected an integer"),
    ({"mode": "c"}, "mode", "must be one of a, b"),
    ({"flag": 1}, "flag", "expected true or false"),
    ({"gian": 1.0}, "gian", "unknown key"),
])
def test_config_errors_name_file_key_and_reason(data, key, why):
    with pytest.raises(ConfigError) as exc:
        read_section(_Demo, Section(data, "f.yaml", "demo"))
    assert exc.value.file == "f.yaml" and exc.value.key == f"demo.{key}" and why in exc.value.reason


def test_construction_and_replace_are_checked_with_the_same_bounds():
    with pytest.raises(ConfigError, match="gain: must be >= 0.5"):
        _Demo(gain=0.1)
    with pytest.raises(ConfigError, match=r"limit_rad: must be <= 45"):
        dataclasses.replace(_Demo(), limit_rad=math.radians(46.0))
    # the field keeps its own value: no degree round trip is stored
    x = math.radians(12.0)
    assert _Demo(limit_rad=x).limit_rad == x and _Demo(weights=[1, 2, 3]).weights == (1.0, 2.0, 3.0)


def test_param_bindings_read_write_and_check_the_declaration():
    b = {p.name: p for p in param_bindings(_Demo)}
    assert list(b) == ["DEMO_GAIN", "DEMO_LIMIT", "DEMO_W_XY", "DEMO_W_Z", "DEMO_STEPS"]
    d = _Demo()
    assert b["DEMO_LIMIT"].read(d) == pytest.approx(10.0) and b["DEMO_LIMIT"].unit == "deg"
    assert b["DEMO_W_XY"].write(d, 7.0).weights == (7.0, 7.0, 3.0)
    assert b["DEMO_STEPS"].type == "INT32" and b["DEMO_GAIN"].type == "REAL32"
    # the reasons are the config file's words
    assert b["DEMO_GAIN"].check(0.1) == "must be >= 0.5"
    assert b["DEMO_GAIN"].check(math.inf) == "must be finite"
    assert b["DEMO_STEPS"].check(2.5) == "expected an integer"
    assert b["DEMO_LIMIT"].check(45.0) == "" and b["DEMO_LIMIT"].check(45.01) == "must be <= 45"


def test_command_line_values_use_the_declaration():
    p = argparse.ArgumentParser(exit_on_error=False)
    p.add_argument("--gain", type=arg_type(_Demo, "gain"))
    assert p.parse_args(["--gain", "3"]).gain == 3.0
    with pytest.raises(argparse.ArgumentError, match="must be >= 0.5"):
        p.parse_args(["--gain", "0.1"])
    with pytest.raises(argparse.ArgumentError, match="expected a number"):
        p.parse_args(["--gain", "fast"])


def test_a_default_outside_its_own_bounds_is_refused_at_declaration():
    with pytest.raises(ValueError, match="does not satisfy its own declaration"):
        tunable(100.0, unit="s", min=0.0, max=10.0, description="bad")


def test_every_registry_parameter_has_the_bounds_of_its_declaration():
    # GIVEN the controller's registry, WHEN a parameter is looked up, THEN its bounds are the
    # field declaration's, and a value just outside is refused with the config file's reason
    from firmware_model.control.attitude_mpc import AttitudeMpcTuning
    from firmware_model.control.flight_controller import FormationManagerTuning
    from firmware_model.control.position_mpc import PositionMpcTuning
    from firmware_model.control.reference_generator import ReferenceGeneratorTuning
    from firmware_model.mission.commander_settings import CommanderConfig
    from firmware_model.mission.executor import FlightTaskConfig
    from firmware_model.control.pid.tuning import AttitudePTuning, PositionPidTuning, RatePidTuning
    from test_parameters import _registry
    _, _, reg = _registry()
    declared = {b.name: b for cls in (AttitudeMpcTuning, PositionMpcTuning, ReferenceGeneratorTuning,
                                      FormationManagerTuning, CommanderConfig, FlightTaskConfig,
                                      PositionPidTuning, AttitudePTuning, RatePidTuning)
                for b in param_bindings(cls)}
    assert len(declared) >= 35 + 42                             # 42 of the PID baseline (PX4's names)
    for name, b in declared.items():
        s = reg.spec(name)
        assert s is not None, name
        assert (s.min, s.max, s.unit, s.description) == (b.min, b.max, b.unit, b.description), name
        r = reg.set(name, b.max * 1.01 + 1.0)
        assert not r.accepted and f"must be <= {b.max:g}" in r.reason, (name, r.reason)


def test_config_file_and_param_set_refuse_the_same_value(tmp_path):
    # MPC_POS_TILT is declared once (1..45 deg): the YAML key and PARAM_SET agree on 46
    from foldquad_core.config import CONFIGS_DIR
    from firmware_model.control.position_mpc import load_position_mpc_tuning
    from test_parameters import _registry
    text = (CONFIGS_DIR / "tuning" / "position_mpc.yaml").read_text()
    bad = tmp_path / "position_mpc.yaml"
    bad.write_text(text.replace("roll_pitch_command_limit_deg: 12.0", "roll_pitch_command_limit_deg: 46.0"))
    with pytest.raises(ConfigError) as exc:
        load_position_mpc_tuning(bad)
    assert exc.value.key == "position_mpc.roll_pitch_command_limit_deg" and exc.value.reason == "must be <= 45"
    _, _, reg = _registry()
    r = reg.set("MPC_POS_TILT", 46.0)
    assert not r.accepted and "must be <= 45" in r.reason and r.value == pytest.approx(12.0)
