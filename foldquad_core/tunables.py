"""Tunable parameters: one declaration each, one validator for every way in.

A tunable is a field of a frozen settings dataclass (``AttitudeMpcTuning``,
``CommanderConfig``, ...) declared with :func:`tunable`: its default, bounds, unit,
one-line description and, if the ground station may change it, its MAVLink parameter
name(s), all as field metadata. From that single declaration:

* :func:`validate` (called in the dataclass's ``__post_init__``) checks programmatic
  construction and every ``dataclasses.replace``;
* :func:`read_section` reads the YAML section (through :class:`~foldquad_core.config.Section`,
  so a bad value is a :class:`~foldquad_core.config.ConfigError` naming file, key and value);
* :func:`arg_type` / :func:`arg_choices` give argparse what a command-line option needs;
* :func:`param_bindings` gives the controller's MAVLink parameter table
  (``firmware_model.parameters`` turns each binding into a ``ParamSpec``; PARAM_SET is
  checked with :func:`check_number` against the same bounds), and that table generates the
  parameter table of ``docs/ground-station.md`` (a test compares them).

All of them end in :func:`check_number` (numbers) or the few lines of :meth:`Tunable.parse`
(booleans, strings, lists): there is no second copy of a bound anywhere.

How to add a parameter
----------------------
1. Add a field to the settings dataclass that owns the value, e.g. in ``CommanderConfig``::

       battery_low_v: float = tunable(14.0, unit="V", min=9.0, max=17.0,
                                      description="battery low threshold: warn",
                                      param="BAT_LOW_V")

   Bounds are inclusive (``min_exclusive=True`` for "> min"); a list field takes
   ``length=`` and one :class:`Param` per element group (``param=Param("X", (0,))``);
   ``degrees=True`` keeps the field in radians but reads/shows degrees (YAML key
   ``*_deg``); a string field takes ``choices=``; an ``int`` default makes an INT32.
   Cross-field rules (``a <= b``) stay in the class's ``__post_init__`` after
   ``validate(self)``.
2. Put the key in the YAML file the class reads (the key is the field name; for
   ``degrees=True`` the ``_rad`` suffix reads ``_deg``). Nothing else reads the file:
   the class's loader calls :func:`read_section`.
3. If it has ``param=``, it is in the MAVLink table as soon as its dataclass is
   (``firmware_model.parameters.build_registry`` lists the dataclasses), and a set
   rebuilds whatever that dataclass feeds. Regenerate the docs table with
   ``python -m firmware_model.parameters`` and paste it into ``docs/ground-station.md``
   (``tests/test_parameters.py`` fails until you do).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from foldquad_core.config import ConfigError, Section, check_number

#: Field-metadata key under which :func:`tunable` stores the :class:`Tunable`.
METADATA_KEY = "tunable"

_KINDS = (bool, int, float, str, tuple)


@dataclass(frozen=True)
class Param:
    """A MAVLink parameter bound to a tunable field (or to some elements of a list field).

    Attributes
    ----------
    name : str
        PX4-style name, at most 16 upper-case characters.
    indices : tuple of int
        For a list field: the elements one value sets (several = one value for all);
        empty for a scalar field.
    unit, description : str or None
        Override the field's (the elements of a weight vector have different units).
    """

    name: str
    indices: tuple[int, ...] = ()
    unit: str | None = None
    description: str | None = None


@dataclass(frozen=True)
class Tunable:
    """The declaration of one tunable field (stored as field metadata by :func:`tunable`).

    Attributes
    ----------
    unit : str
        Unit of the value as configured and shown (degrees for ``degrees=True``).
    description : str
        One line.
    min, max : float or None
        Bounds in ``unit``, inclusive (``min_exclusive``: strictly above ``min``); for a
        list field they bound every element.
    min_exclusive : bool
    length : int or None
        Number of elements of a list field.
    choices : tuple of str or None
        Allowed values of a string field.
    degrees : bool
        The field holds radians; config files, command lines and parameters use degrees.
    params : tuple of Param
        The MAVLink parameters that read and set this field.
    """

    unit: str
    description: str
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    length: int | None = None
    choices: tuple[str, ...] | None = None
    degrees: bool = False
    params: tuple[Param, ...] = ()

    def reason(self, value: Any, kind: type) -> str:
        """Why an external value (config units) is not acceptable for a field of ``kind``, or ``""``."""
        if kind is bool:
            return "" if isinstance(value, bool) else "expected true or false"
        if kind is str:
            if not isinstance(value, str):
                return "expected a string"
            if self.choices is not None and value not in self.choices:
                return f"must be one of {', '.join(self.choices)}"
            return ""
        if kind is tuple:
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                return "expected a list of numbers"
            if self.length is not None and len(value) != self.length:
                return f"expected {self.length} values, got {len(value)}"
            for i, x in enumerate(value):
                why = check_number(x, min=self.min, max=self.max, min_exclusive=self.min_exclusive)
                if why:
                    return f"element {i}: {why}"
            return ""
        return check_number(value, min=self.min, max=self.max, min_exclusive=self.min_exclusive,
                            integer=kind is int)

    def parse(self, value: Any, kind: type, file: str, key: str) -> Any:
        """Validate an external value and return the field's value (radians for ``degrees``).

        Raises
        ------
        ConfigError
            Naming ``file``, ``key`` (``key[i]`` for a bad list element) and the value.
        """
        why = self.reason(value, kind)
        if why:
            if why.startswith("element "):
                i, why = why[len("element "):].split(": ", 1)
                raise ConfigError(file, f"{key}[{i}]", value[int(i)], why)
            raise ConfigError(file, key, value, why)
        if kind is tuple:
            return tuple(math.radians(float(x)) if self.degrees else float(x) for x in value)
        if kind is float:
            return math.radians(float(value)) if self.degrees else float(value)
        if kind is int:
            return int(value)
        return value

    def to_external(self, value: Any) -> Any:
        """The field's value in config units (degrees for ``degrees``)."""
        if not self.degrees:
            return value
        if isinstance(value, tuple):
            return tuple(math.degrees(x) for x in value)
        return math.degrees(value)


def tunable(default: Any, *, unit: str, description: str, min: float | None = None,
            max: float | None = None, min_exclusive: bool = False, length: int | None = None,
            choices: Sequence[str] | None = None, degrees: bool = False,
            param: str | Param | Sequence[Param] | None = None) -> Any:
    """A dataclass field declared as a tunable (see the module docstring).

    ``default`` is in the field's own unit (radians for ``degrees=True``); its type
    (bool, int, float, str, tuple of floats) is the field's kind. ``param`` is a name
    (scalar field), a :class:`Param` or a sequence of them.
    """
    if not isinstance(default, _KINDS):
        raise TypeError(f"tunable default {default!r}: expected bool, int, float, str or tuple")
    if param is None:
        params: tuple[Param, ...] = ()
    elif isinstance(param, str):
        params = (Param(param),)
    elif isinstance(param, Param):
        params = (param,)
    else:
        params = tuple(param)
    spec = Tunable(unit=unit, description=description, min=min, max=max, min_exclusive=min_exclusive,
                   length=length, choices=tuple(choices) if choices is not None else None,
                   degrees=degrees, params=params)
    kind = _kind(default)
    why = spec.reason(spec.to_external(default), kind)
    if why:
        raise ValueError(f"tunable default {default!r} does not satisfy its own declaration: {why}")
    return dataclasses.field(default=default, metadata={METADATA_KEY: spec})


def _kind(value: Any) -> type:
    for k in _KINDS:           # bool before int: True is an int
        if isinstance(value, k):
            return k
    raise TypeError(f"not a tunable value: {value!r}")


def fields(cls_or_obj: Any) -> Iterator[tuple[dataclasses.Field, Tunable, type]]:
    """``(field, declaration, kind)`` of every tunable field, in declaration order."""
    for f in dataclasses.fields(cls_or_obj):
        spec = f.metadata.get(METADATA_KEY)
        if spec is not None:
            yield f, spec, _kind(f.default)


def config_key(f: dataclasses.Field, spec: Tunable) -> str:
    """The YAML key of a tunable field (``*_rad`` fields declared ``degrees`` read ``*_deg``)."""
    if spec.degrees and f.name.endswith("_rad"):
        return f.name[: -len("_rad")] + "_deg"
    return f.name


def config_keys(cls: type) -> tuple[str, ...]:
    """The YAML keys of the tunable fields of ``cls``."""
    return tuple(config_key(f, s) for f, s, _ in fields(cls))


def declaration(cls: type, name: str) -> Tunable:
    """The :class:`Tunable` of field ``name`` of ``cls`` (KeyError if it is not tunable)."""
    for f, spec, _ in fields(cls):
        if f.name == name:
            return spec
    raise KeyError(f"{cls.__name__}.{name} is not a tunable field")


def validate(obj: Any) -> None:
    """Check every tunable field of a (frozen) dataclass instance; call from ``__post_init__``.

    Numbers are stored as ``float``/``int`` and lists as tuples of float, so a tuning
    built from YAML and one built in code compare equal.

    Raises
    ------
    ConfigError
        File ``<ClassName>``, key = the field name.
    """
    where = f"<{type(obj).__name__}>"
    for f, spec, kind in fields(obj):
        value = getattr(obj, f.name)
        if kind is tuple and isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
            value = tuple(value)
        try:
            external = spec.to_external(value)
        except TypeError:          # not a number: parse names it
            external = value
        spec.parse(external, kind, where, f.name)      # raises ConfigError naming the field
        if kind is tuple:
            value = tuple(float(x) for x in value)
        elif kind is float:
            value = float(value)
        elif kind is int:
            value = int(value)
        # the field keeps its own value (no degree round trip): only the type is normalised
        object.__setattr__(obj, f.name, value)


def read_section(cls: type, sec: Section, *, extra_keys: Sequence[str] = (),
                 check_unknown: bool = True) -> dict[str, Any]:
    """The tunable fields of ``cls`` read from one config section, as constructor kwargs.

    A missing key takes the field's default. ``extra_keys`` are other keys the section
    may hold (read by the caller).

    Raises
    ------
    ConfigError
        For an unknown key (``check_unknown``) or a bad value, naming file, key and value.
    """
    if check_unknown:
        sec.check_known(config_keys(cls) + tuple(extra_keys))
    out: dict[str, Any] = {}
    for f, spec, kind in fields(cls):
        key = config_key(f, spec)
        if sec.has(key):
            out[f.name] = spec.parse(sec.raw(key), kind, sec.file, sec.key(key))
        else:
            out[f.name] = f.default
    return out


def arg_type(cls: type, name: str) -> Callable[[str], Any]:
    """An argparse ``type=`` that checks a command-line value against the field's declaration.

    A bad value makes argparse print one usage line and exit 2, naming the option.
    """
    spec = declaration(cls, name)
    kind = next(k for f, _, k in fields(cls) if f.name == name)

    def convert(text: str) -> Any:
        value: Any = text
        if kind in (int, float):
            try:
                value = int(text) if kind is int else float(text)
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"{text!r}: {'expected an integer' if kind is int else 'expected a number'}") from None
        why = spec.reason(value, kind)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r}: {why} {spec.unit}".rstrip())
        return value
    convert.__name__ = name      # argparse names the type in its message
    return convert


def arg_choices(cls: type, name: str) -> tuple[str, ...]:
    """The declared choices of a string field (for argparse ``choices=``)."""
    choices = declaration(cls, name).choices
    if choices is None:
        raise KeyError(f"{cls.__name__}.{name} declares no choices")
    return choices


@dataclass(frozen=True)
class ParamBinding:
    """One MAVLink parameter of a tunable field: its table row and how to read and write it.

    Attributes
    ----------
    name, unit, description : str
    type : str
        ``"INT32"`` for an integer field, else ``"REAL32"``.
    min, max : float
    min_exclusive : bool
    field : str
        The dataclass field.
    indices : tuple of int
        Elements of a list field (empty for a scalar).
    degrees : bool
    """

    name: str
    type: str
    min: float
    max: float
    min_exclusive: bool
    unit: str
    description: str
    field: str
    indices: tuple[int, ...]
    degrees: bool

    def read(self, obj: Any) -> float:
        """The parameter's value (in its unit) from a settings instance."""
        v = getattr(obj, self.field)
        if self.indices:
            v = v[self.indices[0]]
        return float(math.degrees(v) if self.degrees else v)

    def check(self, value: Any) -> str:
        """Why ``value`` may not be set (``""`` if it may): :func:`check_number` on the declaration."""
        return check_number(value, min=self.min, max=self.max, min_exclusive=self.min_exclusive,
                            integer=self.type == "INT32")

    def write(self, obj: Any, value: float) -> Any:
        """A copy of ``obj`` with the parameter set (``dataclasses.replace``: re-validates)."""
        v: Any = math.radians(value) if self.degrees else value
        if self.type == "INT32":
            v = int(v)
        if self.indices:
            t = list(getattr(obj, self.field))
            for i in self.indices:
                t[i] = v
            v = tuple(t)
        return dataclasses.replace(obj, **{self.field: v})


def param_bindings(cls: type) -> list[ParamBinding]:
    """The MAVLink parameters declared on the tunable fields of ``cls``, in field order.

    Raises
    ------
    ValueError
        If a parameter's field declares no finite ``min`` and ``max`` (the table needs both),
        or an index is outside the field's ``length``.
    """
    out = []
    for f, spec, kind in fields(cls):
        for p in spec.params:
            if spec.min is None or spec.max is None:
                raise ValueError(f"{cls.__name__}.{f.name}: parameter {p.name} needs min and max")
            if p.indices and (kind is not tuple or spec.length is None
                              or not all(0 <= i < spec.length for i in p.indices)):
                raise ValueError(f"{cls.__name__}.{f.name}: parameter {p.name} indices {p.indices} "
                                 f"do not fit the field")
            if kind is tuple and not p.indices:
                raise ValueError(f"{cls.__name__}.{f.name}: parameter {p.name} of a list field needs indices")
            out.append(ParamBinding(
                name=p.name, type="INT32" if kind is int else "REAL32", min=float(spec.min),
                max=float(spec.max), min_exclusive=spec.min_exclusive,
                unit=p.unit if p.unit is not None else spec.unit,
                description=p.description if p.description is not None else spec.description,
                field=f.name, indices=p.indices, degrees=spec.degrees))
    return out


__all__ = ["METADATA_KEY", "Param", "ParamBinding", "Tunable", "arg_choices", "arg_type", "check_number",
           "config_key", "config_keys", "declaration", "fields", "param_bindings", "read_section", "tunable",
           "validate"]
