"""Tiny PNG line plots with numpy, zlib and struct only (the benchmark must not need matplotlib).

A figure is a vertical stack of panels; each panel has axes with ticks, optional log scales, a title and
a legend. Text uses a built-in 5x7 bitmap font (upper case, digits and a little punctuation).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

_GLYPHS = {
    "0": "01110 10001 10011 10101 11001 10001 01110", "1": "00100 01100 00100 00100 00100 00100 01110",
    "2": "01110 10001 00001 00010 00100 01000 11111", "3": "11111 00010 00100 00010 00001 10001 01110",
    "4": "00010 00110 01010 10010 11111 00010 00010", "5": "11111 10000 11110 00001 00001 10001 01110",
    "6": "00110 01000 10000 11110 10001 10001 01110", "7": "11111 00001 00010 00100 01000 01000 01000",
    "8": "01110 10001 10001 01110 10001 10001 01110", "9": "01110 10001 10001 01111 00001 00010 01100",
    "A": "01110 10001 10001 11111 10001 10001 10001", "B": "11110 10001 10001 11110 10001 10001 11110",
    "C": "01110 10001 10000 10000 10000 10001 01110", "D": "11100 10010 10001 10001 10001 10010 11100",
    "E": "11111 10000 10000 11110 10000 10000 11111", "F": "11111 10000 10000 11110 10000 10000 10000",
    "G": "01110 10001 10000 10111 10001 10001 01111", "H": "10001 10001 10001 11111 10001 10001 10001",
    "I": "01110 00100 00100 00100 00100 00100 01110", "J": "00111 00010 00010 00010 00010 10010 01100",
    "K": "10001 10010 10100 11000 10100 10010 10001", "L": "10000 10000 10000 10000 10000 10000 11111",
    "M": "10001 11011 10101 10101 10001 10001 10001", "N": "10001 10001 11001 10101 10011 10001 10001",
    "O": "01110 10001 10001 10001 10001 10001 01110", "P": "11110 10001 10001 11110 10000 10000 10000",
    "Q": "01110 10001 10001 10001 10101 10010 01101", "R": "11110 10001 10001 11110 10100 10010 10001",
    "S": "01111 10000 10000 01110 00001 00001 11110", "T": "11111 00100 00100 00100 00100 00100 00100",
    "U": "10001 10001 10001 10001 10001 10001 01110", "V": "10001 10001 10001 10001 10001 01010 00100",
    "W": "10001 10001 10001 10101 10101 10101 01010", "X": "10001 10001 01010 00100 01010 10001 10001",
    "Y": "10001 10001 10001 01010 00100 00100 00100", "Z": "11111 00001 00010 00100 01000 10000 11111",
    " ": "00000 00000 00000 00000 00000 00000 00000", ".": "00000 00000 00000 00000 00000 01100 01100",
    ",": "00000 00000 00000 00000 01100 00100 01000", ":": "00000 01100 01100 00000 01100 01100 00000",
    "-": "00000 00000 00000 11111 00000 00000 00000", "+": "00000 00100 00100 11111 00100 00100 00000",
    "/": "00000 00001 00010 00100 01000 10000 00000", "%": "11000 11001 00010 00100 01000 10011 00011",
    "(": "00010 00100 01000 01000 01000 00100 00010", ")": "01000 00100 00010 00010 00010 00100 01000",
    "=": "00000 00000 11111 00000 11111 00000 00000", "_": "00000 00000 00000 00000 00000 00000 11111",
    "<": "00010 00100 01000 10000 01000 00100 00010", ">": "01000 00100 00010 00001 00010 00100 01000",
    "?": "01110 10001 00001 00010 00100 00000 00100",
}
FONT = {ch: np.array([[c == "1" for c in row] for row in rows.split()], dtype=bool) for ch, rows in _GLYPHS.items()}

#: Series colours (RGB), used in order.
PALETTE = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (255, 127, 14), (148, 103, 189), (140, 86, 75),
           (227, 119, 194), (127, 127, 127))
WHITE, BLACK, GREY, LIGHT = (255, 255, 255), (0, 0, 0), (120, 120, 120), (232, 232, 232)


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as an 8-bit RGB PNG."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {rgb.shape}")
    h, w, _ = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, w * 3)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    Path(path).write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6))
                           + chunk(b"IEND", b""))


class Canvas:
    """An RGB pixel buffer with lines, rectangles and text; (x, y) in pixels from the top left."""

    def __init__(self, width: int, height: int, background=WHITE):
        self.pixels = np.empty((height, width, 3), dtype=np.uint8)
        self.pixels[:] = background

    @property
    def size(self) -> tuple[int, int]:
        return self.pixels.shape[1], self.pixels.shape[0]

    def rect(self, x0: int, y0: int, x1: int, y1: int, color) -> None:
        w, h = self.size
        x0, x1 = sorted((max(0, min(w, int(x0))), max(0, min(w, int(x1)))))
        y0, y1 = sorted((max(0, min(h, int(y0))), max(0, min(h, int(y1)))))
        self.pixels[y0:y1, x0:x1] = color

    def line(self, x0: float, y0: float, x1: float, y1: float, color, width: int = 1, dash: int = 0) -> None:
        n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
        t = np.linspace(0.0, 1.0, n)
        if dash:
            t = t[(np.arange(n) // dash) % 2 == 0]
        xs = np.rint(x0 + (x1 - x0) * t).astype(int)
        ys = np.rint(y0 + (y1 - y0) * t).astype(int)
        w, h = self.size
        lo, hi = -(width // 2), width - width // 2
        for dx in range(lo, hi):
            for dy in range(lo, hi):
                px, py = xs + dx, ys + dy
                ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
                self.pixels[py[ok], px[ok]] = color

    def polyline(self, xs: np.ndarray, ys: np.ndarray, color, width: int = 1, dash: int = 0) -> None:
        pts = [(x, y) for x, y in zip(xs, ys, strict=True) if np.isfinite(x) and np.isfinite(y)]
        if len(pts) == 1:
            self.rect(pts[0][0] - 2, pts[0][1] - 2, pts[0][0] + 3, pts[0][1] + 3, color)
        for (xa, ya), (xb, yb) in zip(pts[:-1], pts[1:], strict=True):
            self.line(xa, ya, xb, yb, color, width, dash)

    def marker(self, x: float, y: float, color, radius: int = 3) -> None:
        if np.isfinite(x) and np.isfinite(y):
            self.rect(x - radius, y - radius, x + radius + 1, y + radius + 1, color)

    def text(self, x: float, y: float, string: str, color=BLACK, scale: int = 1, anchor: str = "left") -> None:
        """Draw ``string`` with its top at ``y``; ``anchor`` is left, center or right of ``x``."""
        string = string.upper()
        width = text_width(string, scale)
        x = x - width / 2 if anchor == "center" else x - width if anchor == "right" else x
        w, h = self.size
        for k, ch in enumerate(string):
            glyph = FONT.get(ch, FONT["?"])
            if scale > 1:
                glyph = np.kron(glyph, np.ones((scale, scale), dtype=bool))
            ys, xs = np.nonzero(glyph)
            px = int(round(x)) + k * 6 * scale + xs
            py = int(round(y)) + ys
            ok = (px >= 0) & (px < w) & (py >= 0) & (py < h)
            self.pixels[py[ok], px[ok]] = color

    def vertical_text(self, x: float, y: float, string: str, color=BLACK) -> None:
        """Draw ``string`` reading bottom to top, centred on ``y``, its left edge at ``x``."""
        tmp = Canvas(text_width(string) + 2, 8)
        tmp.text(1, 0, string, color)
        rotated = np.rot90(tmp.pixels)
        mask = (rotated != 255).any(axis=2)
        h, w = mask.shape
        y0 = int(round(y - h / 2))
        ys, xs = np.nonzero(mask)
        px, py = int(x) + xs, y0 + ys
        cw, ch = self.size
        ok = (px >= 0) & (px < cw) & (py >= 0) & (py < ch)
        self.pixels[py[ok], px[ok]] = rotated[ys[ok], xs[ok]]


def text_width(string: str, scale: int = 1) -> int:
    return max(len(string) * 6 - 1, 0) * scale


def short_number(v: float) -> str:
    """A compact tick label: 1.5K, 2M, 0.25, 10."""
    if v == 0:
        return "0"
    for limit, suffix in ((1e6, "M"), (1e3, "K")):
        if abs(v) >= limit:
            return f"{v / limit:g}{suffix}"
    return f"{v:.3g}"


def nice_ticks(lo: float, hi: float, count: int = 5) -> np.ndarray:
    """Round tick values (steps of 1, 2 or 5 times a power of ten) covering ``[lo, hi]``."""
    if not hi > lo:
        hi = lo + 1.0
    raw = (hi - lo) / max(count, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return np.arange(math.ceil(lo / step - 1e-9) * step, hi + 1e-9 * step, step)


@dataclass
class Series:
    """One line of a panel; ``dash`` > 0 draws it dashed (for limits), ``markers`` draws its points."""

    label: str
    x: np.ndarray
    y: np.ndarray
    color: tuple[int, int, int] | None = None
    dash: int = 0
    markers: bool = False


@dataclass
class Panel:
    """Axes with a title, axis labels and lines; ``y_range`` fixes the y limits, else they fit the data."""

    title: str
    xlabel: str
    ylabel: str
    series: list[Series] = field(default_factory=list)
    log_x: bool = False
    log_y: bool = False
    y_range: tuple[float, float] | None = None


def _axis(values: list[np.ndarray], log: bool, fixed=None) -> tuple[float, float, np.ndarray]:
    data = np.concatenate([np.asarray(v, float).ravel() for v in values]) if values else np.zeros(1)
    data = data[np.isfinite(data) & ((data > 0) if log else True)]
    if fixed is not None:
        lo, hi = fixed
    elif data.size == 0:
        lo, hi = (1.0, 10.0) if log else (0.0, 1.0)
    else:
        lo, hi = float(data.min()), float(data.max())
    if log:
        lo, hi = math.floor(math.log10(lo) + 1e-9), math.ceil(math.log10(hi) - 1e-9)
        hi = max(hi, lo + 1)
        return float(lo), float(hi), np.arange(lo, hi + 1)
    if fixed is None:
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
        lo, hi = lo - pad if lo < 0 or lo - pad >= 0 else 0.0, hi + pad
    ticks = nice_ticks(lo, hi)
    return lo, hi, ticks


def _draw_panel(canvas: Canvas, panel: Panel, x0: int, y0: int, width: int, height: int) -> None:
    left, right, top, bottom = x0 + 62, x0 + width - 14, y0 + 22, y0 + height - 34
    xs = [s.x for s in panel.series]
    ys = [s.y for s in panel.series]
    xlo, xhi, xticks = _axis(xs, panel.log_x)
    ylo, yhi, yticks = _axis(ys, panel.log_y, panel.y_range)

    def px(v):
        v = np.asarray(v, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.log10(v) if panel.log_x else v
        return left + (v - xlo) / max(xhi - xlo, 1e-12) * (right - left)

    def py(v):
        v = np.asarray(v, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.log10(v) if panel.log_y else v
        return bottom - (v - ylo) / max(yhi - ylo, 1e-12) * (bottom - top)

    canvas.text((left + right) / 2, y0 + 6, panel.title, BLACK, anchor="center")
    for t in yticks:
        y = bottom - (t - ylo) / max(yhi - ylo, 1e-12) * (bottom - top)
        if top - 1 <= y <= bottom + 1:
            canvas.line(left, y, right, y, LIGHT)
            canvas.text(left - 5, y - 3, short_number(10.0 ** t if panel.log_y else t), GREY, anchor="right")
    for t in xticks:
        x = left + (t - xlo) / max(xhi - xlo, 1e-12) * (right - left)
        if left - 1 <= x <= right + 1:
            canvas.line(x, top, x, bottom, LIGHT)
            canvas.text(x, bottom + 5, short_number(10.0 ** t if panel.log_x else t), GREY, anchor="center")
    canvas.line(left, bottom, right, bottom, BLACK)
    canvas.line(left, top, left, bottom, BLACK)
    canvas.text((left + right) / 2, bottom + 18, panel.xlabel, BLACK, anchor="center")
    canvas.vertical_text(x0 + 4, (top + bottom) / 2, panel.ylabel)
    for k, s in enumerate(panel.series):
        color = s.color or PALETTE[k % len(PALETTE)]
        X, Y = px(s.x), py(s.y)
        canvas.polyline(X, Y, color, width=1 if s.dash else 2, dash=s.dash)
        if s.markers:
            for a, b in zip(X, Y, strict=True):
                canvas.marker(a, b, color)
    # legend, top right inside the axes
    ly = top + 5
    for k, s in enumerate(panel.series):
        if not s.label:
            continue
        color = s.color or PALETTE[k % len(PALETTE)]
        tx = right - 6 - text_width(s.label)
        canvas.rect(tx - 24, ly, right - 2, ly + 10, WHITE)
        canvas.line(tx - 20, ly + 4, tx - 6, ly + 4, color, width=2, dash=s.dash)
        canvas.text(tx, ly + 1, s.label, BLACK)
        ly += 12


def save_figure(path: str | Path, panels: list[Panel], width: int = 720, panel_height: int = 260) -> None:
    """Draw ``panels`` stacked vertically into a PNG at ``path``."""
    canvas = Canvas(width, panel_height * len(panels))
    for k, panel in enumerate(panels):
        _draw_panel(canvas, panel, 0, k * panel_height, width, panel_height)
    write_png(path, canvas.pixels)
