"""The one place that imports pymavlink: MAVLink 2, common dialect.

pymavlink reads the ``MAVLINK20`` environment variable when ``mavutil`` is first imported;
without it the first packets a connection sends are MAVLink 1. Every module of the
project takes pymavlink from here, so the variable is set before any import of it.
``mavutil`` (connections, a few MB of imports) is loaded on first use only, so the two
processes, which need just the dialect, do not pay for it.
"""

from __future__ import annotations

import os
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

__all__ = ["mavlink2", "mavutil"]


def __getattr__(name: str) -> Any:
    if name == "mavutil":
        from pymavlink import mavutil
        return mavutil
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
