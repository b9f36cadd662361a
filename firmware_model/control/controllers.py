"""The registry of controllers: a name → a constructor of a :class:`ControlLaw`.

``controller`` (``configs/tuning/controller.yaml``, ``--controller NAME`` on ``foldquad sim``,
``foldquad run`` and ``foldquad-fc``, the campaign factor ``controller``, the MAVLink
parameter ``FQ_CTRL``) names one entry of :data:`CONTROLLERS`:

* ``paper`` — the paper's scheme exactly (:class:`~firmware_model.control.mpc_cascade.MpcCascade`
  with every part off; the golden figures);
* ``default`` — the same cascade with the parts of issue 16 switched on by its preset
  (``presets.default`` in the tuning file);
* ``pid`` — PX4's multicopter PID cascade (:class:`~firmware_model.control.pid.law.PidLaw`,
  gains in ``configs/tuning/pid.yaml``; docs/pid.md), the baseline.

Adding a controller: write a class with the :class:`ControlLaw` methods
(estimate + reference + arm state in, collective thrust + torque out), a constructor
``make(airframe, tuning, control_rate_hz, initial_formation) -> ControlLaw``, and append one
:class:`ControllerEntry` to :data:`CONTROLLERS`. The CLI choices, the campaign factor, the
MAVLink parameter's range and the error for a bad name follow from this tuple. ``FQ_CTRL``
is the entry's index in it, so entries are only ever appended.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from foldquad_core.airframe import Airframe
from foldquad_core.config import CONFIGS_DIR, ConfigError, load_yaml
from foldquad_core.tunables import read_section, tunable, validate
from firmware_model.control.control_law import ControlLaw
from firmware_model.control.mpc_cascade import CascadeParts, MpcCascade

#: The tuning a constructor gets: :class:`firmware_model.control.flight_controller.ControllerTuning`
#: (not imported: flight_controller imports this module).
ControllerTuning = Any

#: The controller tuning file: the name in force and the presets of the cascade.
TUNING_FILE_CONTROLLER = CONFIGS_DIR / "tuning" / "controller.yaml"

#: ``make(airframe, tuning, control_rate_hz, initial_formation) -> ControlLaw``.
ControllerConstructor = Callable[[Airframe, ControllerTuning, int, str], ControlLaw]


@dataclass(frozen=True)
class ControllerEntry:
    """One controller of the registry: its name, a one-line description, its constructor."""

    name: str
    description: str
    make: ControllerConstructor


def _make_paper(airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int,
                initial_formation: str) -> ControlLaw:
    return MpcCascade("paper", airframe, tuning, control_rate_hz, initial_formation, CascadeParts())


def _make_default(airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int,
                  initial_formation: str) -> ControlLaw:
    return MpcCascade("default", airframe, tuning, control_rate_hz, initial_formation, tuning.controller.parts)


def _make_pid(airframe: Airframe, tuning: ControllerTuning, control_rate_hz: int,
              initial_formation: str) -> ControlLaw:
    # imported when a PID is built (FQ_CTRL or --controller pid), not at every start of the
    # cascade-flown controller process (~6 ms of its start-up)
    from firmware_model.control.pid.law import PidLaw
    return PidLaw(airframe, tuning.pid, control_rate_hz, tuning.position.sample_time_s)


#: Every controller, in FQ_CTRL order (append only).
CONTROLLERS: tuple[ControllerEntry, ...] = (
    ControllerEntry("paper", "the paper's switching MPC cascade, exactly", _make_paper),
    ControllerEntry("default", "the cascade with the parts of its preset switched on (issue 16)", _make_default),
    ControllerEntry("pid", "PX4's multicopter PID cascade, tuned for this airframe (the baseline)", _make_pid),
)

#: The names of :data:`CONTROLLERS`, in order.
CONTROLLER_NAMES: tuple[str, ...] = tuple(e.name for e in CONTROLLERS)


class UnknownControllerError(ValueError):
    """A controller name that is not in the registry (the message names the value and the choices)."""


def controller_entry(name: str) -> ControllerEntry:
    """The registry entry of ``name``.

    Raises
    ------
    UnknownControllerError
        ``controller 'x': not one of paper, default``.
    """
    for e in CONTROLLERS:
        if e.name == name:
            return e
    raise UnknownControllerError(f"controller {name!r}: not one of {', '.join(CONTROLLER_NAMES)}")


def controller_index(name: str) -> int:
    """``FQ_CTRL``'s value for ``name`` (its index in :data:`CONTROLLERS`)."""
    return CONTROLLER_NAMES.index(controller_entry(name).name)


@dataclass(frozen=True)
class ControllerSelection:
    """The controller in force and the parts of the ``default`` cascade (``controller.yaml``)."""

    name: str = tunable("paper", unit="", choices=CONTROLLER_NAMES,
                        description="the controller that flies (paper, default, ...)")
    parts: CascadeParts = CascadeParts()

    def __post_init__(self) -> None:
        validate(self)


def load_controller_selection(path: str | Path = TUNING_FILE_CONTROLLER,
                              name: str | None = None) -> ControllerSelection:
    """The ``controller`` section (the name) and ``presets.default`` (the parts) of ``path``.

    ``name`` overrides the file's (``--controller``, the campaign factor).

    Raises
    ------
    ConfigError
        Naming the file, the key and the value (an unknown name lists the choices).
    UnknownControllerError
        For an override that is not in the registry.
    """
    cfg = load_yaml(path)
    sel = read_section(ControllerSelection, cfg.section("controller"))
    if name is not None:
        controller_entry(name)      # raises naming the value and the choices
        sel["name"] = name
    presets = cfg.section("presets")
    presets.check_known(("default",))
    parts = read_section(CascadeParts, presets.section("default")) if presets.has("default") else {}
    try:
        return ControllerSelection(sel["name"], CascadeParts(**parts))
    except ConfigError as exc:      # the dataclass names itself; name the file instead
        raise ConfigError(str(path), exc.key, exc.value, exc.reason) from None


__all__ = ["CONTROLLERS", "CONTROLLER_NAMES", "ControllerConstructor", "ControllerEntry", "ControllerSelection",
           "TUNING_FILE_CONTROLLER", "UnknownControllerError", "controller_entry", "controller_index",
           "load_controller_selection"]
