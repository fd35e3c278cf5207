"""Side-by-side video panels (wrist camera | left gel | right gel | text) written as H.264 mp4 with PyAV.

Used by `gelfusion render` and `gelfusion eval --video`. The file is written to a temporary name
and renamed when complete, so an interrupted run never leaves a truncated mp4 behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np


def tile_panel(
    images: list[np.ndarray], height: int = 192, labels: list[str] | None = None
) -> np.ndarray:
    """Resize each (H, W, 3) uint8 image to `height` (keeping aspect) and place them left to right."""
    tiles = []
    for i, img in enumerate(images):
        h, w = img.shape[:2]
        width = max(2, round(w * height / h))
        tile = cv2.resize(
            np.ascontiguousarray(img), (width, height), interpolation=cv2.INTER_NEAREST
        )
        if labels is not None and i < len(labels) and labels[i]:
            cv2.putText(tile, labels[i], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
        tiles.append(tile)
    return np.concatenate(tiles, axis=1)


def text_strip(lines: list[str], height: int, width: int = 220) -> np.ndarray:
    """A dark panel with a few lines of text (attention weights, forces, step)."""
    strip = np.full((height, width, 3), 24, np.uint8)
    for i, line in enumerate(lines):
        cv2.putText(
            strip, line, (6, 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1
        )
    return strip


def bar_strip(values: dict[str, float], height: int, width: int = 160) -> np.ndarray:
    """Horizontal bars in [0, 1], e.g. the attention weights W_V, W_T^l, W_T^r."""
    strip = np.full((height, width, 3), 24, np.uint8)
    colours = [(80, 160, 255), (255, 140, 60), (90, 220, 120), (220, 220, 80)]
    row = max(18, height // max(1, len(values) + 1))
    for i, (name, v) in enumerate(values.items()):
        y = 8 + i * row
        x1 = 50 + int((width - 58) * float(np.clip(v, 0, 1)))
        cv2.rectangle(strip, (50, y), (x1, y + row - 6), colours[i % len(colours)], -1)
        cv2.putText(
            strip, f"{name}", (4, y + row - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (230, 230, 230), 1
        )
    return strip


class VideoWriter:
    """Append (H, W, 3) uint8 frames; `close()` finalises and atomically renames to `path`."""

    def __init__(self, path: str | os.PathLike, fps: int = 10):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.fps = fps
        self._container = None
        self._stream = None

    def write(self, frame: np.ndarray) -> None:
        import av

        # H.264 with yuv420p needs even dimensions.
        h, w = frame.shape[:2]
        frame = frame[: h - h % 2, : w - w % 2]
        if self._container is None:
            self._container = av.open(str(self.tmp), mode="w", format="mp4")
            self._stream = self._container.add_stream("libx264", rate=self.fps)
            self._stream.width, self._stream.height = frame.shape[1], frame.shape[0]
            self._stream.pix_fmt = "yuv420p"
            self._stream.options = {"crf": "23", "preset": "veryfast"}
        vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
        for packet in self._stream.encode(vf):
            self._container.mux(packet)

    def close(self) -> Path | None:
        if self._container is None:
            return None
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        self._container = None
        os.replace(self.tmp, self.path)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        elif self._container is not None:
            self._container.close()
            self.tmp.unlink(missing_ok=True)
