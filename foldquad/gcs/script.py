"""What every ground-station script shares: its ``--url`` option and its exit codes.

A script under ``tools/`` builds its parser with :func:`script_parser` and runs its body
through :func:`run_script`, which turns the client's errors into one line on stderr and
the documented exit code (:data:`~foldquad.gcs.protocol.EXIT_OK` … ``EXIT_LINK``, 130
on Ctrl-C) — the same codes as ``foldquad-gcs``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from foldquad.gcs.protocol import DEFAULT_URL, GcsError
from foldquad_core.cli_options import NON_NEGATIVE, OneLineParser, bounded, usage_error
from foldquad_core.config import ConfigError

#: The exit codes, as argparse epilog text.
EXIT_CODES_HELP = ("exit codes: 0 done; 1 the vehicle refused or failed (a MAV_RESULT or MAV_MISSION_RESULT "
                   "other than ACCEPTED, or the flight did not reach its goal); 2 bad command line, mission "
                   "or config file; 3 no answer (heartbeat or ACK timeout after retries); 4 the connection "
                   "could not be opened; 130 interrupted")


#: argparse type: a finite number > 0 (else the usage error names the value); the
#: project's one numeric check (:func:`foldquad_core.config.check_number`).
positive_float = bounded(float, min=0.0, min_exclusive=True)
#: argparse type: a finite number >= 0.
non_negative_float = NON_NEGATIVE


def script_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """An argument parser with the options every script takes.

    ``--url`` (default :data:`~foldquad.gcs.protocol.DEFAULT_URL`, PX4's ground-station port
    14550, as ``foldquad-gcs``) and ``--heartbeat-timeout`` (s); the exit codes are in the
    ``--help`` epilog.
    """
    p = OneLineParser(prog=prog, description=description, epilog=EXIT_CODES_HELP)
    p.add_argument("--url", default=DEFAULT_URL,
                   help=f"pymavlink connection URL (default {DEFAULT_URL}: where the vehicle sends "
                        f"ground-station traffic; udpin:127.0.0.1:14540 + instance is the API port)")
    p.add_argument("--heartbeat-timeout", type=positive_float, default=10.0, metavar="S",
                   help="wait this long for the vehicle's heartbeat, s (default 10)")
    return p


def run_script(prog: str, body: Callable[[], int]) -> int:
    """Run ``body()`` and return its exit code; a :class:`GcsError` becomes one line
    ``prog: message`` on stderr and its code, a bad file (:class:`ConfigError`) exit 2,
    Ctrl-C exit 130."""
    try:
        return body()
    except GcsError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return exc.exit_code
    except ConfigError as exc:
        return usage_error(prog, exc)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
