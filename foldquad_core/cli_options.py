"""Command-line plumbing shared by every console command.

``foldquad``, ``foldquad-sitl``, ``foldquad-fc`` and ``foldquad-gcs`` build their parsers
from these pieces, so an option that several commands have is spelled, typed and
validated once:

* :func:`shared_options` — a parent parser with the options many commands share:
  ``--config``, ``--instance``, ``--seed``, ``--out``, ``-q/--quiet`` (each command picks
  the ones it has and words the help of ``--config``/``--out``, whose meaning differs);
* :func:`timing_options` — the HIL timing emulation of ``foldquad run`` and ``foldquad-sitl``;
* :func:`bounded` — an argparse ``type=`` on :func:`foldquad_core.config.check_number`,
  the validator of the config files and of MAVLink PARAM_SET;
* :class:`OneLineParser` and :func:`usage_error` — the one way a bad value ends: one line
  on stderr, ``PROG: ...`` naming the option (or the file, key and value), exit code 2.
  Argparse's own errors (a bad option value) go the same way.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any, NoReturn

from foldquad_core.airframe import UnknownFormationError
from foldquad_core.config import ConfigError, check_number
from foldquad_core.hil.exit_codes import EXIT_USAGE
from foldquad_core.hil.stream import HIL_BASE_PORT

#: What a bad value raises anywhere below a command: a config error (file, key, value), a
#: formation the airframe does not have, or a ValueError naming the option.
BAD_VALUE_ERRORS = (ConfigError, UnknownFormationError, ValueError)


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line (``PROG: error: ...``) and exit 2.

    Sub-parsers made with ``add_subparsers`` are of the same class.
    """

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see --help)\n")


def usage_error(prog: str, exc: BaseException) -> int:
    """Print a bad value as one line on stderr and return exit code 2.

    ``ConfigError`` already reads ``FILE: KEY: reason (got VALUE)``; an unknown formation
    prints its message without ``KeyError``'s quotes.
    """
    text = exc.args[0] if isinstance(exc, UnknownFormationError) and exc.args else str(exc)
    print(f"{prog}: {' '.join(str(text).split())}", file=sys.stderr)
    return EXIT_USAGE


def bounded(kind: type = float, *, min: float | None = None, max: float | None = None,
            min_exclusive: bool = False) -> Callable[[str], Any]:
    """An argparse ``type=``: parse ``kind`` (int or float) and check it with ``check_number``."""
    def convert(text: str) -> Any:
        try:
            value = int(text) if kind is int else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {'expected an integer' if kind is int else 'expected a number'}") from None
        why = check_number(value, min=min, max=max, min_exclusive=min_exclusive, integer=kind is int)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r}: {why}")
        return value
    convert.__name__ = kind.__name__
    return convert


#: ``--instance``: HIL port 4560 + instance (and the GCS ports + instance) must stay a port.
INSTANCE = bounded(int, min=0, max=65535 - HIL_BASE_PORT)
#: ``--seed``: numpy's seed sequence takes non-negative integers.
SEED = bounded(int, min=0, max=2 ** 63 - 1)
#: A duration override, s.
DURATION_S = bounded(float, min=0.0, min_exclusive=True)
#: A non-negative amount (latencies, jitters, scale factors).
NON_NEGATIVE = bounded(float, min=0.0)


def shared_options(*, config: tuple[str | None, str] | None = None, instance: str | None = None,
                   seed: bool = False, out: tuple[str | None, str] | None = None,
                   quiet: str | None = None) -> argparse.ArgumentParser:
    """A parent parser (``parents=[...]``) with the shared options a command has.

    Parameters
    ----------
    config : (default, help), optional
        ``--config``: the command's main config file or name.
    instance : str, optional
        Help of ``--instance`` (int >= 0, default 0).
    seed : bool
        ``--seed`` (int >= 0; default: the scenario's).
    out : (default, help), optional
        ``--out``: output folder or file.
    quiet : str, optional
        Help of ``-q/--quiet`` (``args.quiet``): what the command then leaves out.
    """
    p = argparse.ArgumentParser(add_help=False)
    if config is not None:
        p.add_argument("--config", default=config[0], help=config[1])
    if instance is not None:
        p.add_argument("--instance", type=INSTANCE, default=0, help=instance)
    if seed:
        p.add_argument("--seed", type=SEED, help="noise seed (default: the scenario's)")
    if out is not None:
        p.add_argument("--out", default=out[0], help=out[1])
    if quiet is not None:
        p.add_argument("-q", "--quiet", action="store_true", help=quiet)
    return p


def estimator_options() -> argparse.ArgumentParser:
    """A parent parser with ``--estimator truth|ekf`` and ``--aiding mocap|gps`` (default: the scenario's).

    The same choices as the scenario keys ``estimator`` and ``aiding`` (docs/estimation.md).
    """
    from foldquad_core.scenario import AIDINGS, ESTIMATORS
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--estimator", choices=ESTIMATORS,
                   help="what the controller flies on: ekf (the onboard EKF on the simulated sensors) or truth "
                        "(the SITL's truth + the scenario's estimate noise, the paper's setup); default: the "
                        "scenario's (ekf)")
    p.add_argument("--aiding", choices=AIDINGS,
                   help="the EKF's position source, with barometer and magnetometer (default: the scenario's, mocap)")
    return p


def timing_options(targets_file: str, target_help: str) -> argparse.ArgumentParser:
    """The HIL timing emulation options (lockstep) of ``foldquad run`` and ``foldquad-sitl``."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--target", help=target_help)
    p.add_argument("--targets-file", default=targets_file, help="target profiles YAML")
    p.add_argument("--slowdown", type=NON_NEGATIVE, help="actuator delay += controller compute time x F (lockstep)")
    p.add_argument("--compute-jitter-ms", type=NON_NEGATIVE,
                   help="with a compute-time scale: + U(0, this) ms per command")
    p.add_argument("--latency-ms", type=NON_NEGATIVE, help="controller-to-actuator latency, mean, ms (lockstep)")
    p.add_argument("--actuator-jitter-ms", type=NON_NEGATIVE, help="± uniform spread of --latency-ms, ms")
    p.add_argument("--sensor-latency-ms", type=NON_NEGATIVE,
                   help="sensor-to-controller latency, mean, ms (lockstep)")
    p.add_argument("--sensor-jitter-ms", type=NON_NEGATIVE, help="± uniform spread of --sensor-latency-ms, ms")
    return p


def timing_from_args(args: argparse.Namespace):
    """:class:`~foldquad_core.targets.HilTiming` from :func:`timing_options`'s values.

    Raises
    ------
    ConfigError, ValueError
        Naming the targets file key or the option (e.g. a jitter without its latency).
    """
    from foldquad_core.targets import resolve_hil_timing

    for name in ("slowdown", "latency_ms", "compute_jitter_ms", "actuator_jitter_ms", "sensor_latency_ms",
                 "sensor_jitter_ms"):
        v = getattr(args, name)
        # the parser checks these; a Namespace built in code gets the same answer
        if v is not None and check_number(v, min=0.0):
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {v}")
    return resolve_hil_timing(args.target, args.targets_file, slowdown=args.slowdown,
                              compute_jitter_ms=args.compute_jitter_ms, sensor_latency_ms=args.sensor_latency_ms,
                              sensor_jitter_ms=args.sensor_jitter_ms, actuator_latency_ms=args.latency_ms,
                              actuator_jitter_ms=args.actuator_jitter_ms)


__all__ = ["BAD_VALUE_ERRORS", "DURATION_S", "INSTANCE", "NON_NEGATIVE", "OneLineParser", "SEED", "bounded",
           "shared_options", "timing_from_args", "timing_options", "usage_error"]
