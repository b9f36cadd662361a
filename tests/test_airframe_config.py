"""Airframe config: loading, every bad-config error, the CAD-table fit tool, the CLI exit code."""

from __future__ import annotations

import dataclasses
import math
import warnings
import numpy as np
import pytest
import yaml

from foldquad_core.airframe import airframe_from_section, load_airframe
from foldquad_core.constants import GRAVITY_M_S2
from foldquad.airframe_fit import (
    airframe_to_yaml,
    fit_airframe,
    read_inertia_table,
    relative_errors,
    table_formations,
)
from foldquad_core.config import ConfigError, load_yaml
from foldquad_core.geometry import inertia_geometry_kgm2

PAPER_TABLE = {  # NOTES.md §1: the paper's CAD inertia table, kg·m²
    "X": (0.004233, 0.004380, 0.007834),
    "H": (0.005885, 0.001812, 0.006918),
    "Y": (0.005042, 0.003096, 0.007369),
    "T": (0.003654, 0.003917, 0.006792),
}
CSV_HEADER = "name,theta1_deg,theta2_deg,theta3_deg,theta4_deg,ixx_kgm2,iyy_kgm2,izz_kgm2\n"


# -- the shipped file ---------------------------------------------------------------
def test_shipped_airframe_matches_the_paper(airframe):
    # Paper: 1 kg vehicle, 0.15 m arms; formations X, H, Y, T with the CAD table.
    assert airframe.mass_kg == pytest.approx(1.0, abs=1e-6)  # masses rounded to 1e-6 kg in the file
    assert airframe.arm_length_m == 0.15
    assert airframe.formation_names == ("X", "H", "Y", "T")
    deg = {"X": (45, 45, 45, 45), "H": (0, 0, 0, 0), "Y": (45, 0, 0, 45), "T": (0, 90, 90, 0)}
    for name, table in PAPER_TABLE.items():
        f = airframe.formation(name)
        assert f.inertia_table_kgm2 == table
        np.testing.assert_allclose(np.degrees(f.arm_angles_rad), deg[name], atol=1e-12)
    assert airframe.hover_thrust_n == pytest.approx(airframe.mass_kg * GRAVITY_M_S2, rel=1e-15)


def test_load_by_path_equals_load_by_name(airframe, airframe_yaml, write_yaml):
    path = write_yaml(airframe_yaml)
    af = load_airframe(path)
    assert af.file == str(path)
    assert af.mass_kg == airframe.mass_kg and af.formations == airframe.formations


def test_unknown_formation_name_is_a_key_error_naming_the_known_ones(airframe):
    with pytest.raises(KeyError) as exc:
        airframe.formation("Q")
    msg = str(exc.value)
    assert "'Q'" in msg and airframe.file in msg
    for name in ("X", "H", "Y", "T"):
        assert name in msg


# -- bad configs: each error names the file, the dotted key and the bad value -------
def _set(data: dict, dotted: str, value) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        data = data[p]
    data[last] = value


def _delete(data: dict, dotted: str) -> None:
    *parents, last = dotted.split(".")
    for p in parents:
        data = data[p]
    del data[last]


BAD_VALUES = [
    # (case, dotted key to set, YAML value text, key named in the error, value text in the error, reason)
    ("wrong type", "mass_body_kg", '"heavy"', "mass_body_kg", "'heavy'", "expected a number"),
    ("bool is not a number", "arm_length_m", "true", "arm_length_m", "True", "expected a number"),
    ("NaN", "motor_time_constant_s", ".nan", "motor_time_constant_s", "nan", "must be finite"),
    ("inf", "mass_motor_kg", ".inf", "mass_motor_kg", "inf", "must be finite"),
    ("-inf in a list", "body_inertia_kgm2", "[0.001, -.inf, 0.001]", "body_inertia_kgm2[1]", "-inf",
     "must be finite"),
    ("negative mass", "mass_body_kg", "-0.5", "mass_body_kg", "-0.5", "must be > 0"),
    ("negative arm mass", "mass_arm_kg", "-0.01", "mass_arm_kg", "-0.01", "must be >= 0"),
    ("thrust max == min", "motor_thrust_max_n", "0.0", "motor_thrust_max_n", "0.0", "must be > 0"),
    ("thrust max < min", "motor_thrust_min_n", "7.0", "motor_thrust_max_n", "6.0",
     "must be > motor_thrust_min_n"),
    ("servo max == min", "servo_max_deg", "0.0", "servo_max_deg", "0.0", "must be > servo_min_deg"),
    ("servo range above 90", "servo_max_deg", "120", "servo_max_deg", "120", "must be <= 90"),
    ("too weak to fly", "motor_thrust_max_n", "2.0", "motor_thrust_max_n", "2.0", "cannot lift"),
    ("list of wrong length", "body_inertia_kgm2", "[0.001, 0.001]", "body_inertia_kgm2", "[0.001, 0.001]",
     "expected 3 values"),
    ("formation angle above the servo range", "formations.T.arm_angles_deg", "[0, 95, 90, 0]",
     "formations.T.arm_angles_deg[1]", "95.0", "outside the servo range"),
    ("formation angle below the servo range", "formations.X.arm_angles_deg", "[45, 45, -5, 45]",
     "formations.X.arm_angles_deg[2]", "-5.0", "outside the servo range"),
    ("formation inertia negative", "formations.H.inertia_table_kgm2", "[0.005, -0.001, 0.006]",
     "formations.H.inertia_table_kgm2[1]", "-0.001", "must be > 0"),
    ("formations not a mapping", "formations", "[X, H]", "formations", "['X', 'H']", "expected a mapping"),
    ("no formations", "formations", "{}", "formations", "{}", "at least one formation"),
]


@pytest.mark.parametrize("case,dotted,yaml_value,key,shown,reason", BAD_VALUES,
                         ids=[c[0] for c in BAD_VALUES])
def test_bad_value_names_file_key_and_value(airframe_yaml, write_yaml, case, dotted, yaml_value, key,
                                            shown, reason):
    # GIVEN the shipped file with one value replaced (parsed from YAML text, so .nan/.inf are real YAML)
    _set(airframe_yaml, dotted, yaml.safe_load(yaml_value))
    path = write_yaml(airframe_yaml)
    # WHEN it is loaded THEN a ConfigError names the file, the dotted key and the bad value
    with pytest.raises(ConfigError) as exc:
        load_airframe(path)
    err = exc.value
    assert err.file == str(path)
    assert err.key == key
    msg = str(err)
    assert msg.startswith(f"{path}: {key}: ")
    assert f"(got {shown})" in msg
    assert reason in msg
    assert "\n" not in msg  # one line, so the CLI can print it as is


def test_servo_range_narrower_than_a_formation_is_rejected(airframe_yaml, write_yaml):
    # GIVEN servos that only reach 80°, while T asks for 90° on arms 2 and 3
    airframe_yaml["servo_max_deg"] = 80.0
    path = write_yaml(airframe_yaml)
    with pytest.raises(ConfigError) as exc:
        load_airframe(path)
    assert exc.value.key == "formations.T.arm_angles_deg[1]"
    assert exc.value.value == 90
    assert "outside the servo range [0.0, 80.0] deg" in str(exc.value)


@pytest.mark.parametrize("dotted", ["mass_body_kg", "servo_rate_limit_deg_s", "formations.Y.inertia_table_kgm2",
                                    "formations.H.arm_angles_deg"])
def test_missing_key_names_the_key(airframe_yaml, write_yaml, dotted):
    _delete(airframe_yaml, dotted)
    path = write_yaml(airframe_yaml)
    with pytest.raises(ConfigError) as exc:
        load_airframe(path)
    assert exc.value.key == dotted
    assert str(exc.value) == f"{path}: {dotted}: missing required key (got None)"


@pytest.mark.parametrize("dotted,typo", [("", "mas_body_kg"), ("formations.T", "arm_angle_deg")])
def test_unknown_key_is_rejected_as_a_typo(airframe_yaml, write_yaml, dotted, typo):
    target = airframe_yaml
    for p in filter(None, dotted.split(".")):
        target = target[p]
    target[typo] = 1.0
    path = write_yaml(airframe_yaml)
    with pytest.raises(ConfigError) as exc:
        load_airframe(path)
    key = f"{dotted}.{typo}" if dotted else typo
    assert exc.value.key == key
    assert f"{path}: {key}: unknown key (allowed: " in str(exc.value)
    assert "(got 1.0)" in str(exc.value)


def test_optional_keys_take_their_defaults(airframe_yaml, write_yaml):
    # motor_height_m and drag_coefficient_n_s_m are optional (defaults 0.0)
    del airframe_yaml["motor_height_m"], airframe_yaml["drag_coefficient_n_s_m"]
    af = load_airframe(write_yaml(airframe_yaml))
    assert af.motor_height_m == 0.0 and af.drag_coefficient_n_s_m == 0.0


def test_invalid_yaml_and_missing_file_are_config_errors(tmp_path, write_yaml):
    path = write_yaml("mass_body_kg: [1, 2\n")
    with pytest.raises(ConfigError, match="invalid YAML") as exc:
        load_airframe(path)
    assert exc.value.file == str(path)
    with pytest.raises(ConfigError, match="file not found"):
        load_airframe(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match=r"no such config in configs/airframes \(available: .*foldquad"):
        load_airframe("no_such_airframe")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_airframe(write_yaml("- 1\n- 2\n", "list.yaml"))


# -- CLI contract: `foldquad airframe --config BAD.yaml` → exit 2, one line on stderr --
def test_cli_bad_airframe_exits_2_with_one_line(airframe_yaml, write_yaml, capsys):
    from foldquad.cli import main

    airframe_yaml["mass_body_kg"] = -1.0
    path = write_yaml(airframe_yaml, "bad.yaml")
    code = main(["airframe", "--config", str(path)])
    captured = capsys.readouterr()
    assert code == 2
    err_lines = captured.err.strip().splitlines()
    assert len(err_lines) == 1, captured.err
    assert "Traceback" not in captured.err
    assert str(path) in err_lines[0] and "mass_body_kg" in err_lines[0] and "-1.0" in err_lines[0]


def test_cli_unknown_formation_exits_2_with_one_line(airframe_yaml, write_yaml, capsys):
    from foldquad.cli import main

    path = write_yaml(airframe_yaml, "good.yaml")
    code = main(["airframe", "--config", str(path), "--formation", "Q"])
    captured = capsys.readouterr()
    assert code == 2
    assert len(captured.err.strip().splitlines()) == 1 and "Traceback" not in captured.err
    assert "'Q'" in captured.err and "known: X, H, Y, T" in captured.err


def test_cli_good_airframe_report_exits_0(capsys):
    from foldquad.cli import main

    assert main(["airframe", "--config", "foldquad", "--formation", "T"]) == 0
    assert "hover thrusts (N)    3.512  1.393  1.393  3.512" in capsys.readouterr().out


# -- the fit tool ----------------------------------------------------------------------
def test_fit_reproduces_the_table_and_the_shipped_parameters(airframe):
    # GIVEN the shipped airframe (its table is the paper's) and the arm mass held at 20 g
    result = fit_airframe(airframe, fixed={"mass_arm_kg": 0.02})
    fitted = result.airframe
    # THEN every diagonal entry is within 2 % of the table (the acceptance bound)
    assert result.max_abs_relative_error < 0.02
    for name, errs in result.relative_errors.items():
        assert max(abs(e) for e in errs) < 0.02, name
    assert result.relative_errors == relative_errors(fitted)
    # total mass and arm length are held; the fixed parameter stays fixed
    assert fitted.mass_kg == pytest.approx(airframe.mass_kg, rel=1e-12)
    assert fitted.arm_length_m == airframe.arm_length_m and fitted.mass_arm_kg == 0.02
    # AND the shipped values are what the tool produces (file rounded to 6 significant digits
    # or 1e-6; a different local minimum would differ by > 1 %)
    for key in ("body_half_length_m", "body_half_width_m", "mass_motor_kg", "mass_body_kg"):
        assert getattr(fitted, key) == pytest.approx(getattr(airframe, key), rel=1e-3), key
    np.testing.assert_allclose(fitted.body_inertia_kgm2, airframe.body_inertia_kgm2, rtol=1e-3)


def test_fit_recovers_known_parameters_from_a_model_generated_table(airframe):
    # GIVEN a table generated by the geometric model itself from known parameters (same total
    # mass: the fit holds the base's total mass), far from the shipped values
    truth = dataclasses.replace(airframe, body_half_length_m=0.07, body_half_width_m=0.10,
                                mass_arm_kg=0.02, mass_motor_kg=0.03,
                                mass_body_kg=airframe.mass_kg - 4 * 0.05,
                                body_inertia_kgm2=(0.0005, 0.0008, 0.0006))
    table = []
    for f in airframe.formations:
        diag = np.diag(inertia_geometry_kgm2(np.asarray(f.arm_angles_rad), truth))
        table.append(dataclasses.replace(f, inertia_table_kgm2=tuple(float(v) for v in diag)))
    # WHEN the shipped airframe is fitted to that table
    with warnings.catch_warnings():
        # LM trial steps in log-space can overflow to inf; those steps are rejected by design
        warnings.simplefilter("ignore", RuntimeWarning)
        result = fit_airframe(table_formations(table, airframe), fixed={"mass_arm_kg": 0.02})
    # THEN the table is matched to rounding and the parameters are recovered (residual 0 is
    # reachable; 1e-9 leaves room for the finite-difference Jacobian's last steps)
    assert result.max_abs_relative_error < 1e-9
    fa = result.airframe
    assert fa.mass_motor_kg == pytest.approx(0.03, rel=1e-6)
    assert fa.body_half_length_m == pytest.approx(0.07, rel=1e-6)
    assert fa.body_half_width_m == pytest.approx(0.10, rel=1e-6)
    np.testing.assert_allclose(fa.body_inertia_kgm2, truth.body_inertia_kgm2, rtol=1e-6)


def test_fit_rejects_fixing_an_unknown_parameter(airframe):
    with pytest.raises(ValueError, match="cannot fix 'arm_length_m'"):
        fit_airframe(airframe, fixed={"arm_length_m": 0.2})


def test_read_inertia_table_reads_rows(tmp_path):
    p = tmp_path / "table.csv"
    p.write_text(CSV_HEADER + "X,45,45,45,45,0.004233,0.004380,0.007834\n"
                 "T, 0, 90, 90, 0, 0.003654, 0.003917, 0.006792\n")
    forms = read_inertia_table(p)
    assert [f.name for f in forms] == ["X", "T"]
    np.testing.assert_allclose(forms[1].arm_angles_rad, [0, math.pi / 2, math.pi / 2, 0], atol=1e-15)
    assert forms[1].inertia_table_kgm2 == PAPER_TABLE["T"]


BAD_ROWS = [
    # (case, file body after the header, key named, value shown)
    ("not a number", "X,45,45,45,45,0.004,abc,0.007\n", "line 2.iyy_kgm2", "'abc'"),
    ("angle above 90", "X,45,95,45,45,0.004,0.004,0.007\n", "line 2.theta2_deg", "95.0"),
    ("negative angle", "X,45,45,45,-1,0.004,0.004,0.007\n", "line 2.theta4_deg", "-1.0"),
    ("nan", "X,45,45,45,45,nan,0.004,0.007\n", "line 2.ixx_kgm2", "nan"),
    ("zero inertia", "X,45,45,45,45,0.004,0.004,0\n", "line 2.izz_kgm2", "0.0"),
    ("missing field", "X,45,45,45,45,0.004,0.004\n", "line 2.izz_kgm2", "''"),
    ("too many fields", "X,45,45,45,45,0.004,0.004,0.007,9\n", "line 2", "'9'"),
    ("bad row after a good one and a blank line", "X,45,45,45,45,0.004,0.004,0.007\n\nH,0,0,0,0,x,1,1\n",
     "line 4.ixx_kgm2", "'x'"),
]


@pytest.mark.parametrize("case,body,key,shown", BAD_ROWS, ids=[r[0] for r in BAD_ROWS])
def test_read_inertia_table_rejects_bad_rows_naming_line_and_column(tmp_path, case, body, key, shown):
    p = tmp_path / "table.csv"
    p.write_text(CSV_HEADER + body)
    with pytest.raises(ConfigError) as exc:
        read_inertia_table(p)
    assert exc.value.file == str(p)
    assert exc.value.key == key
    assert str(exc.value).startswith(f"{p}: {key}: ") and f"(got {shown})" in str(exc.value)


def test_read_inertia_table_rejects_bad_header_and_empty_table(tmp_path):
    p = tmp_path / "table.csv"
    p.write_text("name,a,b\nX,1,2\n")
    with pytest.raises(ConfigError, match="expected columns name,theta1_deg") as exc:
        read_inertia_table(p)
    assert exc.value.key == "<header>"
    p.write_text(CSV_HEADER)
    with pytest.raises(ConfigError, match="no formations"):
        read_inertia_table(p)
    with pytest.raises(ConfigError, match="file not found"):
        read_inertia_table(tmp_path / "missing.csv")


def test_airframe_to_yaml_loads_back(airframe, airframe_yaml, tmp_path):
    # GIVEN a fitted airframe written over the shipped file's other keys
    result = fit_airframe(airframe, fixed={"mass_arm_kg": 0.02}, iterations=5)
    text = airframe_to_yaml(result.airframe, airframe_yaml)
    p = tmp_path / "fitted.yaml"
    p.write_text(text)
    # WHEN it is read back through the validated loader
    back = airframe_from_section(load_yaml(p))
    # THEN the values survive (the writer rounds masses/lengths to 1e-6 and inertias to 1e-8)
    fa = result.airframe
    for key in ("mass_body_kg", "mass_arm_kg", "mass_motor_kg", "body_half_length_m", "body_half_width_m"):
        assert getattr(back, key) == pytest.approx(getattr(fa, key), abs=1e-6), key
    np.testing.assert_allclose(back.body_inertia_kgm2, fa.body_inertia_kgm2, atol=1e-8)
    assert back.formation_names == fa.formation_names
    for f_back, f in zip(back.formations, fa.formations):
        np.testing.assert_allclose(f_back.arm_angles_rad, f.arm_angles_rad, atol=1e-8)
        assert f_back.inertia_table_kgm2 == f.inertia_table_kgm2
    # non-fitted keys are kept from the base file
    assert back.motor_thrust_max_n == airframe.motor_thrust_max_n
    assert back.servo_rate_limit_rad_s == airframe.servo_rate_limit_rad_s


def test_shipped_yaml_round_trips_through_the_writer(airframe, airframe_yaml, tmp_path):
    p = tmp_path / "copy.yaml"
    p.write_text(airframe_to_yaml(airframe, airframe_yaml))
    back = load_airframe(p)
    # the shipped file already holds rounded values, so the round trip is exact
    assert back.mass_body_kg == airframe.mass_body_kg
    assert back.body_inertia_kgm2 == airframe.body_inertia_kgm2
    assert back.formations == airframe.formations
