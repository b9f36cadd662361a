"""Result files written atomically: a temporary file beside the target, then ``os.replace``.

A reader (``foldquad plot``, a second ``foldquad run`` merging, a user's script) sees the
old file or the new one, never half of one, even if the writer is killed mid-write. The
data is not ``fsync``-ed: it survives a process crash, not a power cut.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


def _temp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", **kwargs) -> Iterator[IO]:
    """Open a temporary file for writing; on a clean exit it replaces ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """
    if not any(m in mode for m in "wx"):
        raise ValueError(f"atomic_open is for writing, got mode {mode!r}")
    target = Path(path)
    tmp = _temp_path(target)
    f = open(tmp, mode.replace("x", "w"), **kwargs)
    try:
        yield f
        f.close()
        os.replace(tmp, target)
    except BaseException:
        f.close()
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically."""
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)


def write_json_atomic(path: str | Path, data: object) -> None:
    """``json.dumps(data, indent=2)`` plus a newline, atomically."""
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


__all__ = ["atomic_open", "write_json_atomic", "write_text_atomic"]
