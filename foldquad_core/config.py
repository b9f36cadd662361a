"""Typed, validated reading of YAML config files.

Every config file of the project (airframe, tuning, scenarios) is read through
:class:`Section`, which checks one key at a time and raises :class:`ConfigError`
naming the file, the dotted key and the bad value. The CLI turns a
``ConfigError`` into a one-line message and exit code 2 (no traceback).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

#: Repository ``configs/`` folder (installed editable, so it sits beside the packages).
CONFIGS_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(ValueError):
    """A config value is missing, of the wrong type or out of range.

    Attributes
    ----------
    file : str
        Path of the config file (or ``"<dict>"`` for in-memory configs).
    key : str
        Dotted key path, e.g. ``formations.T.arm_angles_deg[1]``.
    value : Any
        The offending value (``None`` when the key is missing).
    """

    def __init__(self, file: str, key: str, value: Any, reason: str) -> None:
        self.file = file
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(f"{file}: {key}: {reason} (got {value!r})")


_MISSING = object()


class Section:
    """One mapping of a config file, with typed getters that validate.

    Parameters
    ----------
    data : Mapping
        The parsed YAML mapping.
    file : str
        File name used in error messages.
    prefix : str
        Dotted key prefix of this section inside the file.
    """

    def __init__(self, data: Any, file: str, prefix: str = "") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(file, prefix or "<root>", data, "expected a mapping")
        self.data = data
        self.file = file
        self.prefix = prefix

    # -- helpers ---------------------------------------------------------
    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def error(self, name: str, value: Any, reason: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), value, reason)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        if name not in self.data:
            if default is _MISSING:
                raise self.error(name, None, "missing required key")
            return default
        return self.data[name]

    def check_known(self, allowed: Sequence[str]) -> None:
        """Reject keys that are not in ``allowed`` (catches typos such as ``mas_kg``)."""
        for k in self.data:
            if k not in allowed:
                raise self.error(str(k), self.data[k], f"unknown key (allowed: {', '.join(allowed)})")

    # -- typed getters ---------------------------------------------------
    def section(self, name: str, default: Any = _MISSING) -> "Section":
        return Section(self.raw(name, default), self.file, self.key(name))

    def float(
        self,
        name: str,
        default: Any = _MISSING,
        *,
        min: float | None = None,
        max: float | None = None,
        min_exclusive: bool = False,
    ) -> float:
        return check_float(self.raw(name, default), self.file, self.key(name), min=min, max=max,
                           min_exclusive=min_exclusive)

    def int(self, name: str, default: Any = _MISSING, *, min: int | None = None,
            max: int | None = None) -> int:
        v = self.raw(name, default)
        # a YAML integer only (20.0 is not a count); the bounds through the one check
        why = "expected an integer" if isinstance(v, bool) or not isinstance(v, int) else \
            check_number(v, min=min, max=max, integer=True)
        if why:
            raise self.error(name, v, why)
        return v

    def bool(self, name: str, default: Any = _MISSING) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise self.error(name, v, "expected true or false")
        return v

    def str(self, name: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None) -> str:
        v = self.raw(name, default)
        if not isinstance(v, str):
            raise self.error(name, v, "expected a string")
        if choices is not None and v not in choices:
            raise self.error(name, v, f"must be one of {', '.join(choices)}")
        return v

    def floats(
        self,
        name: str,
        length: int | None = None,
        default: Any = _MISSING,
        *,
        min: float | None = None,
        max: float | None = None,
        min_exclusive: bool = False,
    ) -> tuple[float, ...]:
        v = self.raw(name, default)
        if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
            raise self.error(name, v, "expected a list of numbers")
        if length is not None and len(v) != length:
            raise self.error(name, v, f"expected {length} values, got {len(v)}")
        return tuple(
            check_float(x, self.file, f"{self.key(name)}[{i}]", min=min, max=max,
                        min_exclusive=min_exclusive)
            for i, x in enumerate(v)
        )


def check_number(value: Any, *, min: float | None = None, max: float | None = None,
                 min_exclusive: bool = False, integer: bool = False) -> str:
    """Why ``value`` is not an acceptable number, or ``""`` if it is.

    The one numeric check of the project: config files (:func:`check_float`, the
    declared tunables of :mod:`foldquad_core.tunables`), command-line values and MAVLink
    PARAM_SET all call it, so a bound means the same everywhere. ``bool`` is not a number
    (YAML ``true`` for a mass).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return "expected an integer" if integer else "expected a number"
    f = float(value)
    if not math.isfinite(f):
        return "must be finite"
    if integer and f != math.floor(f):
        return "expected an integer"
    if min is not None and (f <= min if min_exclusive else f < min):
        return f"must be {'>' if min_exclusive else '>='} {min:g}"
    if max is not None and f > max:
        return f"must be <= {max:g}"
    return ""


def check_float(v: Any, file: str, key: str, *, min: float | None = None, max: float | None = None,
                min_exclusive: bool = False) -> float:
    """Validate one finite real number, with optional bounds (:func:`check_number`)."""
    why = check_number(v, min=min, max=max, min_exclusive=min_exclusive)
    if why:
        raise ConfigError(file, key, v, why)
    return float(v)


def load_yaml(path: str | Path) -> Section:
    """Parse a YAML file into a root :class:`Section`.

    Raises :class:`ConfigError` for a missing file or invalid YAML.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(str(p), "<file>", str(p), "file not found")
    try:
        # libyaml's parser when present (~10x faster: the controller reads 11 files at start-up),
        # with the same safe constructor and resolver as yaml.safe_load
        data = yaml.load(p.read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise ConfigError(str(p), "<file>", None, f"invalid YAML: {exc}") from None
    return Section(data, str(p))


def resolve_config(name_or_path: str | Path, folder: str) -> Path:
    """Find a config by path, or by bare name in ``configs/<folder>/NAME.yaml``."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return p
    cand = CONFIGS_DIR / folder / f"{name_or_path}.yaml"
    if not cand.is_file():
        available = sorted(x.stem for x in (CONFIGS_DIR / folder).glob("*.yaml"))
        raise ConfigError(str(cand), "<file>", str(name_or_path),
                          f"no such config in configs/{folder} (available: {', '.join(available)})")
    return cand
