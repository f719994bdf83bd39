"""A bird's-eye-view PNG of a classified scan: one pixel per 0.1 m cell, coloured by class.

Points are rasterised with NumPy (within a cell the highest point wins, as seen from above) and the
frame around them (a metre grid with ticks, the legend, the title, the sensor) is drawn with Pillow.
A Matplotlib figure of the same picture took 400-500 ms per scan (1.0-1.4 s for the first, with the
import and font cache), three quarters of ``python -m tenext.infer``'s time per scan; this takes
a few tens of milliseconds.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tenext._atomic import atomic_path
from tenext.viz.colors import CLASS_COLORS, CLASS_NAMES, GT_NAMES

if TYPE_CHECKING:
    from PIL import Image, ImageFont

__all__ = ["bev_image", "bev_picture", "write_bev_png"]

MAX_SIDE = 1600
"""Most pixels along a side of the view; wider views use cells coarser than 0.1 m."""
GRID_RGB = (226, 226, 226)
TEXT_RGB = (30, 30, 30)
MARGIN = {"left": 58, "right": 18, "top": 22, "bottom": 46}
"""Pixels around the view; the top margin grows by `TITLE_LINE` per line of the title."""
TITLE_LINE = 19


def _pixel_col(x: np.ndarray, extent: float, cell: float) -> np.ndarray:
    """The raster column of each x (metres) in a view of ``[-extent, extent]^2`` with ``cell``-metre pixels."""
    return np.floor((np.asarray(x) + extent) / cell).astype(np.int64)


def _pixel_row(y: np.ndarray, extent: float, cell: float) -> np.ndarray:
    """The raster row of each y (metres): rows run +y up, so row 0 is the view's top edge."""
    return np.floor((extent - np.asarray(y)) / cell).astype(np.int64)


def _top_classes(xyz: np.ndarray, classes: np.ndarray, extent: float, cell: float) -> np.ndarray:
    """Per cell of ``[-extent, extent]^2``, the class of its highest point, as (n, n) int64.

    Rows run +y up; 0 where no point falls, else the class sits in the low 3 bits. ``xyz`` must be
    finite.

    Every point's value packs its height (millimetres above the lowest point) above its class, and
    a cell keeps the largest value (`np.maximum.at`), so the result does not depend on the order in
    which NumPy applies repeated indices, which it does not promise.
    """
    classes = np.asarray(classes)
    if classes.size and not 0 <= int(classes.min()) <= int(classes.max()) < len(CLASS_COLORS):
        raise ValueError(f"classes must lie in 0..{len(CLASS_COLORS) - 1} (tenext.viz.point_classes), "
                         f"got {int(classes.min())}..{int(classes.max())}")
    n = int(np.ceil(2 * extent / cell))
    col, row = _pixel_col(xyz[:, 0], extent, cell), _pixel_row(xyz[:, 1], extent, cell)
    inside = (col >= 0) & (col < n) & (row >= 0) & (row < n)
    z = xyz[inside, 2]
    height = np.clip((z - (z.min() if z.size else 0.0)) * 1000.0, 0, 2.0**40).astype(np.int64) + 1
    top = np.zeros(n * n, dtype=np.int64)
    np.maximum.at(top, row[inside] * n + col[inside], (height << 3) | classes[inside].astype(np.int64))
    return top.reshape(n, n)


def _rgb(top: np.ndarray) -> np.ndarray:
    """The colours of `_top_classes`' cells; empty cells white."""
    img = np.full((*top.shape, 3), 255, dtype=np.uint8)
    hit = top > 0
    img[hit] = CLASS_COLORS[top[hit] & 7]
    return img


def bev_image(points: np.ndarray, classes: np.ndarray, extent: float, cell: float = 0.1) -> np.ndarray:
    """RGB uint8 image (rows = +y up) of ``[-extent, extent]^2`` metres.

    Each cell has the colour of its highest point's class; empty cells are white. Non-finite points
    are left out.
    """
    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    ok = np.isfinite(xyz).all(axis=1)
    return _rgb(_top_classes(xyz[ok], np.asarray(classes)[ok], extent, cell))


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled scalable font (Pillow >= 10.1), else its fixed bitmap font."""
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow before 10.1
        return ImageFont.load_default()


def _grid_step(extent: float) -> float:
    """The round spacing (m) that puts 4 to 10 grid lines across the view."""
    for step in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0):
        if 2 * extent / step <= 10:
            return step
    return 1000.0


def bev_picture(points: np.ndarray, classes: np.ndarray, title: str, *, with_truth: bool = False,
                extent: float | None = None) -> Image.Image:
    """The bird's-eye view of ``points`` coloured by ``classes``, framed.

    The frame: a grid in metres with ticks, a legend of the classes present, the title (one line
    per line break), and the sensor at the origin (a triangle facing +x).

    ``extent`` (metres from the origin; default: the 98th percentile of the points' range, at
    least 10 m) bounds the square view.
    """
    from PIL import Image, ImageDraw

    xyz = np.asarray(points, dtype=np.float64)[:, :3]
    ok = np.isfinite(xyz).all(axis=1)
    xyz, cls = xyz[ok], np.asarray(classes)[ok]
    if extent is None:
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        extent = max(10.0, float(np.percentile(r, 98)) if r.size else 10.0)
    cell = max(0.1, 2 * extent / MAX_SIDE)
    top_cls = _top_classes(xyz, cls, extent, cell)
    img = _rgb(top_cls)
    n = img.shape[0]

    step = _grid_step(extent)
    marks = np.arange(np.ceil(-extent / step), np.floor(extent / step) + 1) * step
    col_at = np.clip(_pixel_col(marks, extent, cell), 0, n - 1)  # the pixel column of x = m
    row_at = np.clip(_pixel_row(marks, extent, cell), 0, n - 1)  # the pixel row of y = m
    lines = np.zeros((n, n), dtype=bool)
    lines[:, col_at] = True
    lines[row_at, :] = True
    img[lines & (top_cls == 0)] = GRID_RGB

    title_lines = title.split("\n")
    left, top = MARGIN["left"], MARGIN["top"] + TITLE_LINE * len(title_lines)
    font, small = _font(15), _font(12)
    title_width = max(int(ImageDraw.Draw(Image.new("RGB", (1, 1))).textlength(line, font=font)) for line in title_lines)
    width = max(left + n + MARGIN["right"], title_width + 16)  # a long title widens the picture
    canvas = Image.new("RGB", (width, top + n + MARGIN["bottom"]), "white")
    canvas.paste(Image.fromarray(img), (left, top))
    draw = ImageDraw.Draw(canvas)
    draw.rectangle((left - 1, top - 1, left + n, top + n), outline=TEXT_RGB)
    for m, col, row in zip(marks, col_at, row_at, strict=True):
        label = f"{m:g}"
        x, y = left + int(col), top + int(row)
        draw.line((x, top + n, x, top + n + 5), fill=TEXT_RGB)
        draw.text((x, top + n + 7), label, fill=TEXT_RGB, font=small, anchor="ma")
        draw.line((left - 6, y, left - 1, y), fill=TEXT_RGB)
        draw.text((left - 8, y), label, fill=TEXT_RGB, font=small, anchor="rm")
    draw.text((left + n // 2, top + n + 26), "x (m)", fill=TEXT_RGB, font=small, anchor="ma")
    draw.text((8, top - 8), "y (m)", fill=TEXT_RGB, font=small, anchor="ls")
    for i, line in enumerate(title_lines):
        draw.text((width // 2, 8 + TITLE_LINE * i), line, fill=TEXT_RGB, font=font, anchor="ma")

    sx, sy = left + extent / cell, top + extent / cell  # the sensor at (0, 0)
    draw.polygon([(sx + 8, sy), (sx - 6, sy - 6), (sx - 6, sy + 6)], fill="black")

    names = GT_NAMES if with_truth else CLASS_NAMES
    present = np.unique(cls).tolist()  # the classes of the points drawn
    if present:
        rows = [names[c] for c in present]
        legend_width = max(int(draw.textlength(t, font=small)) for t in rows) + 34
        x0, y0 = left + n - legend_width - 8, top + 8
        draw.rectangle((x0, y0, x0 + legend_width, y0 + 8 + 20 * len(rows)), fill="white", outline=(150, 150, 150))
        for i, (c, text) in enumerate(zip(present, rows, strict=True)):
            yy = y0 + 6 + 20 * i
            draw.rectangle((x0 + 8, yy + 2, x0 + 20, yy + 14), fill=tuple(int(v) for v in CLASS_COLORS[c]))
            draw.text((x0 + 27, yy + 8), text, fill=TEXT_RGB, font=small, anchor="lm")
    return canvas


def write_bev_png(path: str | Path, points: np.ndarray, classes: np.ndarray, title: str, *,
                  with_truth: bool = False, extent: float | None = None) -> Path:
    """Write `bev_picture` of the scan as a PNG, atomically (see `bev_picture` for the view)."""
    picture = bev_picture(points, classes, title, with_truth=with_truth, extent=extent)
    with atomic_path(path, suffix=".png") as tmp:
        picture.save(tmp, format="PNG", compress_level=3)
    return Path(path)
