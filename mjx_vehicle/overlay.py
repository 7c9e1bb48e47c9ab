"""Text and a legend drawn onto video frames: the controller's name, the simulated time and a key
to what the scene draws (path, MPPI horizon, tyre forces, disturbance).

MuJoCo's offscreen renderer draws no text, so glyphs are rasterised once with matplotlib's Agg
backend (its bundled DejaVu Sans Mono: no system font needed) and blended onto the RGB frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

BOX_RGB = np.array([0.0, 0.0, 0.0])
BOX_ALPHA = 0.6
TEXT_RGB = np.array([255.0, 255.0, 255.0])


@cache
def glyph(char: str, height: int) -> np.ndarray:
    """``[height, width]`` coverage in [0, 1] of one character of a monospace font ``height`` px tall."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width = max(1, round(0.46 * height))  # DejaVu Sans Mono advances 0.6 em; the em is 0.75 of the cell
    fig = Figure(figsize=(width / 100, height / 100), dpi=100)
    fig.patch.set_facecolor("black")
    fig.text(0.5, 0.5, char, color="white", family="DejaVu Sans Mono", fontsize=0.75 * height * 72 / 100,
             ha="center", va="center")  # fmt: skip
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    return rgba[:, :, 0].astype(float) / 255.0


def text_mask(text: str, height: int) -> np.ndarray:
    """``[height, width]`` coverage of ``text`` in a monospace font ``height`` px tall."""
    return np.concatenate([glyph(c, height) for c in text], axis=1) if text else np.zeros((height, 0))


@dataclass
class Box:
    """A rectangle of a frame: rows ``top:top+height``, columns ``left:left+width``."""

    top: int
    left: int
    height: int
    width: int

    def slices(self) -> tuple[slice, slice]:
        return slice(self.top, self.top + self.height), slice(self.left, self.left + self.width)


def draw_text(frame: np.ndarray, text: str, top: int, left: int, height: int, align: str = "left") -> Box:
    """Blend ``text`` (white on a dark box, ``height`` px) into ``frame [H, W, 3] uint8`` in place,
    clipped to the frame; ``align="right"`` puts the box's right edge at ``left``. Returns the box."""
    mask = text_mask(text, height)
    pad = max(1, height // 6)
    h, w = mask.shape[0] + 2 * pad, mask.shape[1] + 2 * pad
    if align == "right":
        left -= w
    top, left = max(0, top), max(0, left)
    h, w = min(h, frame.shape[0] - top), min(w, frame.shape[1] - left)
    box = Box(top, left, h, w)
    region = frame[box.slices()].astype(float)
    region = (1 - BOX_ALPHA) * region + BOX_ALPHA * BOX_RGB
    m = np.zeros((h, w))
    mh, mw = min(mask.shape[0], h - pad), min(mask.shape[1], w - pad)
    if mh > 0 and mw > 0:
        m[pad : pad + mh, pad : pad + mw] = mask[:mh, :mw]
    region = region * (1 - m[..., None]) + TEXT_RGB * m[..., None]
    frame[box.slices()] = np.clip(np.rint(region), 0, 255).astype(np.uint8)
    return box


@dataclass
class Overlay:
    """What is written on every frame of one panel: ``label`` (top left), the time (top right) and
    ``legend`` — (RGB colour in [0, 1], text) rows — bottom left. ``height``: text height in px."""

    label: str = ""
    legend: list[tuple[tuple[float, float, float], str]] = field(default_factory=list)
    height: int = 10

    def apply(self, frame: np.ndarray, t: float) -> list[Box]:
        """Draw onto ``frame`` in place; returns the boxes drawn into (nothing outside them changes)."""
        boxes = []
        margin = max(1, self.height // 3)
        if self.label:
            boxes.append(draw_text(frame, self.label, margin, margin, self.height))
        boxes.append(draw_text(frame, f"t = {t:5.1f} s", margin, frame.shape[1] - margin, self.height, "right"))
        row = frame.shape[0] - margin - len(self.legend) * (self.height + 2 * max(1, self.height // 6))
        for colour, text in self.legend:
            box = draw_text(frame, "  " + text, row, margin, self.height)
            swatch = Box(box.top + box.height // 4, box.left + 2, box.height // 2, max(2, round(0.8 * self.height)))
            frame[swatch.slices()] = np.rint(255 * np.asarray(colour[:3])).astype(np.uint8)
            boxes.append(box)
            row += box.height
        return boxes
