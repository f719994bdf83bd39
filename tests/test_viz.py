"""The bird's-eye-view picture: what each cell shows, where points land, and the frame around them."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from tenext.viz import CLASS_COLORS, write_bev_png
from tenext.viz.bev import GRID_RGB, MARGIN, TITLE_LINE, bev_image, bev_picture
from tenext.viz.colors import FALSE_POSITIVE, NOT_TRAVERSABLE, TRAVERSABLE


def test_a_cell_shows_its_highest_point_in_any_input_order() -> None:
    # three points in the cell of (1.05, 2.05), the highest not traversable; one far away, one NaN
    pts = np.array([[1.05, 2.05, 0.2], [1.02, 2.01, 0.9], [1.08, 2.09, -0.3], [30.0, 0.0, 0.0], [np.nan, 0, 0]])
    cls = np.array([TRAVERSABLE, NOT_TRAVERSABLE, TRAVERSABLE, TRAVERSABLE, FALSE_POSITIVE], dtype=np.uint8)
    extent, cell = 5.0, 0.1
    row, col = int((extent - 2.05) / cell), int((1.05 + extent) / cell)
    for seed in range(6):
        order = np.random.default_rng(seed).permutation(len(pts))
        img = bev_image(pts[order], cls[order], extent, cell)
        assert img.shape == (100, 100, 3)
        assert tuple(img[row, col]) == tuple(CLASS_COLORS[NOT_TRAVERSABLE])
        painted = ~(img == 255).all(axis=2)
        assert painted.sum() == 1, "the far point is outside the view, the NaN point nowhere"


def test_the_picture_puts_points_where_their_coordinates_say(tmp_path) -> None:
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-12, 12, (4000, 2)), np.zeros(4000)])
    post = np.array([[6.05, -3.05, 1.0]])  # one obstacle point, higher than the ground
    pts = np.vstack([ground, post])
    cls = np.r_[np.full(len(ground), TRAVERSABLE), NOT_TRAVERSABLE].astype(np.uint8)
    out = write_bev_png(tmp_path / "v.png", pts, cls, "a title\nsecond line", extent=15.0)
    pic = np.asarray(Image.open(out).convert("RGB"))
    n = 300  # 2 x 15 m at 0.1 m
    top = MARGIN["top"] + 2 * TITLE_LINE
    assert pic.shape[0] == top + n + MARGIN["bottom"]
    assert pic.shape[1] >= MARGIN["left"] + n + MARGIN["right"]
    row, col = top + int((15.0 + 3.05) / 0.1), MARGIN["left"] + int((6.05 + 15.0) / 0.1)
    assert tuple(pic[row, col]) == tuple(CLASS_COLORS[NOT_TRAVERSABLE])
    # the 5 m grid: y = 10 m on row (15 - 10) / 0.1, x = 5 m on column (5 + 15) / 0.1, beyond the ground
    left = MARGIN["left"]
    assert tuple(pic[top + 50, left + 5]) == GRID_RGB and tuple(pic[top + 51, left + 5]) == (255, 255, 255)
    assert tuple(pic[top + 5, left + 200]) == GRID_RGB and tuple(pic[top + 5, left + 201]) == (255, 255, 255)
    colours = {tuple(c) for c in pic.reshape(-1, 3)}
    assert tuple(CLASS_COLORS[TRAVERSABLE]) in colours
    assert tuple(CLASS_COLORS[FALSE_POSITIVE]) not in colours, "the legend lists only classes present"
    assert not list(tmp_path.glob("*.tmp*")), "no temporary file left behind"


def test_wide_views_use_coarser_cells_and_long_titles_widen_the_picture() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [150.0, 0.0, 0.0]])
    cls = np.zeros(2, dtype=np.uint8)
    wide = bev_picture(pts, cls, "t", extent=200.0)
    assert wide.size[1] == MARGIN["top"] + TITLE_LINE + 1600 + MARGIN["bottom"]
    narrow = bev_picture(pts, cls, "x" * 300, extent=10.0)
    assert narrow.size[0] > MARGIN["left"] + 200 + MARGIN["right"]


@pytest.mark.parametrize("n_points", [0, 1])
def test_empty_and_single_point_scans_still_give_a_picture(tmp_path, n_points: int) -> None:
    pts = np.zeros((n_points, 3))
    out = write_bev_png(tmp_path / "e.png", pts, np.zeros(n_points, dtype=np.uint8), "empty")
    assert Image.open(out).size[0] > 200


def test_a_class_without_a_colour_is_an_error() -> None:
    with pytest.raises(ValueError, match="classes must lie in 0..4"):
        bev_image(np.zeros((2, 3)), np.array([0, 9], dtype=np.uint8), 5.0)
