"""A fast ``__init__`` for frozen dataclasses built on every tick.

A frozen dataclass's own ``__init__`` stores each field with one ``object.__setattr__`` call
(~0.1 µs a field). :func:`dict_init` gives the class an ``__init__`` with the same signature
(fields, order, defaults) that writes the fields straight into the instance's ``__dict__``:
still frozen (an assignment raises), with the dataclass's fields, eq, repr and replace.
Measured on the controller's per-tick messages (2026-12-24): ControlInput 1.07 → 0.35 µs,
ControlOutput 0.85 → 0.30 µs, ControllerTelemetry 1.5 → 0.75 µs.
"""

from __future__ import annotations

import dataclasses
from typing import TypeVar

T = TypeVar("T")


def dict_init(cls: type[T]) -> type[T]:
    """Give the frozen dataclass ``cls`` (declared with ``init=False``) the ``__init__`` described above.

    Raises TypeError for a class that is not a dataclass, already has its own ``__init__``, or has
    a field with a ``default_factory`` or ``init=False`` (not needed so far, so not handled).
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"dict_init: {cls.__name__} is not a dataclass")
    if "__init__" in cls.__dict__:
        raise TypeError(f"dict_init: {cls.__name__} has its own __init__ (declare it with init=False)")
    fields = dataclasses.fields(cls)
    defaults: dict[str, object] = {}
    params, body = [], []
    for f in fields:
        if f.default_factory is not dataclasses.MISSING or not f.init:
            raise TypeError(f"dict_init: {cls.__name__}.{f.name}: default_factory / init=False not handled")
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            defaults[f"_default_{f.name}"] = f.default
            params.append(f"{f.name}=_default_{f.name}")
        body.append(f"    d[{f.name!r}] = {f.name}")
    src = f"def __init__(self, {', '.join(params)}):\n    d = self.__dict__\n" + "\n".join(body) + "\n"
    namespace: dict[str, object] = {}
    exec(src, dict(defaults), namespace)   # noqa: S102 - source built from the class's own field names
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = f"{cls.__name__}'s fields straight into the instance's dict (foldquad_core.dict_init)."
    cls.__init__ = init   # type: ignore[misc]
    return cls


__all__ = ["dict_init"]
