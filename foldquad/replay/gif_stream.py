"""An animated GIF written frame by frame (memory flat however long the replay), on Pillow.

Pillow's own ``save(save_all=True)`` keeps every frame in memory until it writes the file
(650 frames of a 65 s hover at 10 fps ≈ 150 MB). Here each frame goes to the file as it
comes: only the rectangle that changed since the previous frame (disposal 1, "leave in
place"), quantised (fast octree) to its own 255-colour local palette with the unchanged pixels in it
transparent, LZW-encoded by Pillow
(``GifImagePlugin.getdata``). An unchanged frame is one unchanged pixel. The header has no
global palette and the NETSCAPE2.0 loop extension (loop forever).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from PIL import GifImagePlugin, Image

#: Palette index of "unchanged since the previous frame" (the GIF's transparent colour).
TRANSPARENT = 255
#: Shortest frame delay GIF viewers honour, ms (browsers turn 10 ms into 100 ms).
MIN_FRAME_MS = 20


class GifStream:
    """Write RGB frames of one size to ``path`` as an animated GIF, ``frame_ms`` each
    (rounded to the format's 10 ms)."""

    def __init__(self, path: str | Path, width: int, height: int, frame_ms: float) -> None:
        if not (0 < width < 65536 and 0 < height < 65536):
            raise ValueError(f"GIF frame size {width}x{height} px: each side must be 1..65535")
        self.width, self.height = width, height
        self.delay_ms = max(MIN_FRAME_MS, int(round(frame_ms / 10.0)) * 10)
        self.frames = 0
        self._prev: np.ndarray | None = None
        self._fh = open(path, "wb")
        # header, logical screen (no global colour table), loop forever
        self._fh.write(b"GIF89a" + struct.pack("<HHBBB", width, height, 0, 0, 0))
        self._fh.write(b"!\xff\x0bNETSCAPE2.0\x03\x01" + struct.pack("<H", 0) + b"\x00")

    def add(self, rgb: np.ndarray) -> None:
        """Append one frame, an (height, width, 3) uint8 array."""
        if rgb.shape != (self.height, self.width, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"frame of shape {rgb.shape} {rgb.dtype}: expected ({self.height}, {self.width}, 3) uint8")
        if self._prev is None:
            y0, y1, x0, x1 = 0, self.height, 0, self.width
            changed = None
        else:
            # the three channels OR-ed by hand: np.any(..., axis=2) reduces over an axis of 3 at
            # ~6 ms a 800x440 frame, this takes ~0.6 ms (issue 19: a quarter of a replay's time)
            diff = rgb != self._prev
            changed = diff[:, :, 0] | diff[:, :, 1] | diff[:, :, 2]
            rows, cols = np.flatnonzero(changed.any(axis=1)), np.flatnonzero(changed.any(axis=0))
            if rows.size:
                y0, y1, x0, x1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
            else:
                y0, y1, x0, x1 = 0, 1, 0, 1          # nothing changed: one pixel, as it was
        patch = Image.fromarray(np.ascontiguousarray(rgb[y0:y1, x0:x1]), "RGB")
        # 255 colours of the patch; index 255 = transparent: the unchanged pixels inside the
        # rectangle show the previous frame through it and compress to long runs. Fast octree:
        # 2.8 ms a full frame against median cut's 23 ms (which was a quarter of a replay's time),
        # the same flat plot colours; only the antialiased edges' shades differ
        q = patch.quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        idx = np.asarray(q, dtype=np.uint8).copy()
        if changed is not None:
            idx[~changed[y0:y1, x0:x1]] = TRANSPARENT
        palette = (q.getpalette() or [])[:3 * 255]
        palette += [0] * (3 * 256 - len(palette))
        p = Image.fromarray(idx, "P")
        p.putpalette(palette)
        for chunk in GifImagePlugin.getdata(p, offset=(x0, y0), duration=self.delay_ms, disposal=1,
                                            include_color_table=True, transparency=TRANSPARENT):
            self._fh.write(chunk)
        self._prev = rgb.copy()
        self.frames += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.write(b";")
            self._fh.close()

    def __enter__(self) -> "GifStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["MIN_FRAME_MS", "TRANSPARENT", "GifStream"]
