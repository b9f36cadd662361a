"""Where a by-hand vehicle keeps its flight record (as PX4 writes its logs under ``log/``).

Default ``runs/vehicle-<UTC start time>/`` (``-<instance>`` appended for instances other
than 0, so two vehicles started in the same second keep apart). The SITL picks the time
when it starts and tells the controller over the HIL link (SYSTEM_TIME ``time_unix_usec``,
docs/mavlink.md), so both processes of one vehicle write into the same folder.
"""

from __future__ import annotations

import time
from pathlib import Path

#: Parent folder of by-hand log folders (relative to the working directory).
RUNS_DIR = Path("runs")


def vehicle_log_dir(start_unix_s: float, instance: int = 0, parent: Path = RUNS_DIR) -> Path:
    """``parent/vehicle-YYYYmmddTHHMMSSZ[-instance]`` for a UTC start time in Unix seconds."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_unix_s))
    return parent / (f"vehicle-{stamp}" + (f"-{instance}" if instance else ""))


__all__ = ["RUNS_DIR", "vehicle_log_dir"]
