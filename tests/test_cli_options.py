"""One parent parser for the shared options, one way a bad value ends: one line, exit 2."""

from __future__ import annotations

import argparse

import pytest

from foldquad_core.cli_options import (DURATION_S, INSTANCE, NON_NEGATIVE, SEED, OneLineParser, bounded,
                                       shared_options, usage_error)
from foldquad_core.config import ConfigError


def _parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser, sub-commands by their full name."""
    from firmware_model.fc_process import build_parser as fc
    from foldquad.cli import build_parser as foldquad
    from foldquad.gcs.cli import build_parser as gcs
    from foldquad_sitl.sitl_process import build_parser as sitl

    out = {"foldquad-sitl": sitl(), "foldquad-fc": fc(), "foldquad-gcs": gcs()}
    top = foldquad()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        out[f"foldquad {name}"] = p
    return out


def _action(p: argparse.ArgumentParser, option: str) -> argparse.Action | None:
    return next((a for a in p._actions if option in a.option_strings), None)


@pytest.mark.parametrize("option, kind, commands", [
    ("--instance", INSTANCE, ("foldquad-sitl", "foldquad-fc")),
    ("--seed", SEED, ("foldquad-sitl", "foldquad-fc", "foldquad sim", "foldquad run")),
    ("--duration-s", DURATION_S, ("foldquad-sitl", "foldquad-fc", "foldquad run")),
    ("--latency-ms", NON_NEGATIVE, ("foldquad-sitl", "foldquad run")),
    ("--quiet", None, ("foldquad sim", "foldquad run")),
])
def test_shared_options_are_one_declaration(option, kind, commands):
    # GIVEN the parsers of every command, THEN an option they share has the same type object
    # (validation) everywhere, and every command's parser is the one-line kind
    parsers = _parsers()
    for name in commands:
        a = _action(parsers[name], option)
        assert a is not None, (name, option)
        if kind is not None:
            assert a.type is kind, (name, option)
    assert all(isinstance(p, OneLineParser) for p in parsers.values())


def _exit(capsys, main, argv) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as exc:          # argparse's errors exit from parse_args
        code = exc.code
    return code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("command, argv, words", [
    ("sitl", ["--instance", "-1"], ["--instance", "must be >= 0"]),
    ("sitl", ["--seed", "1.5"], ["--seed", "expected an integer"]),
    ("sitl", ["--latency-ms", "nan"], ["--latency-ms", "must be finite"]),
    ("fc", ["--instance", "70000"], ["--instance", "must be <= 60975"]),
    ("fc", ["--mode", "pid"], ["--mode", "invalid choice"]),
    ("fc", ["--duration-s", "0"], ["--duration-s", "must be > 0"]),
    ("foldquad", ["sim", "--seed", "-4"], ["--seed", "must be >= 0"]),
    ("foldquad", ["run", "--duration-s", "-1"], ["--duration-s", "must be > 0"]),
    ("foldquad", ["sim", "--scenario", "no_such"], ["no_such", "configs/scenarios"]),
    ("gcs", ["--target-system", "300", "clear"], ["--target-system", "must be <= 255"]),
    ("gcs", ["monitor", "--period", "0"], ["--period", "must be > 0"]),
])
def test_a_bad_value_on_any_command_is_one_line_and_exit_2(capsys, command, argv, words):
    from firmware_model.fc_process import main as fc
    from foldquad.cli import main as foldquad
    from foldquad.gcs.cli import main as gcs
    from foldquad_sitl.sitl_process import main as sitl
    main = {"sitl": sitl, "fc": fc, "foldquad": foldquad, "gcs": gcs}[command]
    code, lines = _exit(capsys, main, argv)
    assert code == 2 and len(lines) == 1, lines
    assert all(w in lines[0] for w in words), lines
    assert "Traceback" not in lines[0]


def test_usage_error_formats_config_errors_and_unknown_formations(capsys):
    from foldquad_core.airframe import UnknownFormationError
    assert usage_error("prog", ConfigError("f.yaml", "a.b", 3, "must be <= 2")) == 2
    assert usage_error("prog", UnknownFormationError("unknown formation 'Q' (known: X, H, Y, T)")) == 2
    assert capsys.readouterr().err.splitlines() == ["prog: f.yaml: a.b: must be <= 2 (got 3)",
                                                   "prog: unknown formation 'Q' (known: X, H, Y, T)"]


def test_bounded_types_and_shared_defaults():
    t = bounded(int, min=1, max=3)
    assert t("2") == 2
    for bad in ("0", "4", "2.5", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            t(bad)
    p = OneLineParser(prog="x", parents=[shared_options(config=("c.yaml", "cfg"), instance="i", seed=True,
                                                        out=(".", "o"), quiet="q")])
    a = p.parse_args([])
    assert (a.config, a.instance, a.seed, a.out, a.quiet) == ("c.yaml", 0, None, ".", False)
    assert p.parse_args(["-q", "--instance", "3", "--seed", "7"]).instance == 3


def test_quiet_sim_prints_only_the_acceptance_line(tmp_path, capsys):
    # GIVEN the hover scenario cut to 3 s, without its formation changes (acceptance then fails:
    # the take-off is not over)
    from foldquad.cli import main
    from foldquad_core.config import CONFIGS_DIR
    text = (CONFIGS_DIR / "scenarios" / "hover.yaml").read_text().replace("duration_s: 65.0", "duration_s: 3.0")
    text = text.replace("settle_time_s: 8.0", "settle_time_s: 1.0").replace("hold_time_s: 60.0", "hold_time_s: 1.0")
    head, tail = text.split("formation_schedule:", 1)
    text = head + "formation_schedule: []\n" + tail[tail.index("acceptance:"):]
    scen = tmp_path / "short.yaml"
    scen.write_text(text)
    code = main(["sim", "--scenario", str(scen), "--out", str(tmp_path / "out"), "--no-plot", "--quiet"])
    out, err = capsys.readouterr()
    # THEN stdout has no summary, and the verdict is the one stderr line
    assert out == "" and code == 1
    assert len(err.strip().splitlines()) == 1 and err.startswith("acceptance FAILED")
    assert (tmp_path / "out" / "summary.json").is_file()


@pytest.mark.parametrize("what, module", [("controllers", "foldquad.bench.controllers"),
                                          ("campaign", "foldquad.bench.campaign"),
                                          ("estimator", "foldquad.bench.estimator"),
                                          ("rebuild", "foldquad.bench.rebuild"),
                                          ("gcs-link", "foldquad.bench.gcs_link")])
def test_a_bench_that_ran_exits_0_having_run_once(monkeypatch, what, module):
    # `foldquad bench controllers` used to fall through to the end of the dispatch, where `run_bench`
    # was a local never bound on its branch: an UnboundLocalError after the table was printed. The
    # bench itself is replaced (its figures are tested in its own module): the dispatch calls it
    # exactly once, with --json passed on, and exits 0
    import importlib

    from foldquad.cli import main
    calls = []
    monkeypatch.setattr(importlib.import_module(module), "run_bench", lambda **kw: calls.append(kw) or {})
    assert main(["bench", what, "--json"]) == 0
    assert len(calls) == 1 and calls[0]["json_output"] is True
