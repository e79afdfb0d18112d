"""sweep.png's chart (cosim.chart, drawn with Pillow), read back as pixels."""

import io
import math

import numpy as np
import pytest
from PIL import Image

from cosim.chart import LEGEND_ROWS, Series, frame, point_color, semilog_png

RED, BLUE = (220, 30, 30), (30, 60, 220)


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _near(pixel, color, tol=12) -> bool:
    return bool(np.all(np.abs(np.asarray(pixel) - np.asarray(color)) <= tol))


def test_every_marker_is_where_its_value_lies_on_the_log_axis():
    """The frame is computed here from the data alone (4 % padding in x, 5 % of the log span in y)
    and every marker's centre pixel must be its series' colour."""
    a = Series("a", [0, 1, 2, 3, 4], [1.0, 0.3, 0.1, 0.03, 0.01], RED)
    b = Series("b", [0, 1, 2, 3, 4], [1e-4, 3e-4, 1e-3, 3e-3, 1e-2], BLUE)
    png = semilog_png([a, b], "title", "iteration k", "norm")
    image = _pixels(png)
    assert image.shape == (420, 700, 3)
    f = frame([a, b], 700, 420)
    assert (f.left, f.right, f.top, f.bottom) == pytest.approx((77.0, 682.5, 37.8, 369.6))
    assert (f.x_min, f.x_max) == pytest.approx((-0.16, 4.16))
    assert (f.log_min, f.log_max) == pytest.approx((-4.2, 0.2))
    for s in (a, b):
        for x, y in zip(s.x, s.y):
            if (x, y) in ((4, 0.01), (4, 1e-2)):
                continue          # both series end on the same point: the one drawn last covers it
            col = f.left + (x + 0.16) / 4.32 * (f.right - f.left)
            row = f.bottom - (math.log10(y) + 4.2) / 4.4 * (f.bottom - f.top)
            assert f.pixel(x, y) == pytest.approx((col, row))
            assert _near(image[round(row), round(col)], s.color), (s.label, x, y, image[round(row), round(col)])


def test_the_decades_have_grid_lines_and_labels():
    a = Series("a", [0, 10], [1e-6, 1.0], RED)
    f = frame([a], 700, 420)
    image = _pixels(semilog_png([a], "t", "x", "y"))
    for decade in range(-6, 1):
        row = round(f.pixel(0, 10.0 ** decade)[1])
        # the grid line just inside the box's left edge, away from the line
        assert _near(image[row, round(f.left) + 3], (200, 200, 200), tol=30), decade
        # a label left of the axis: dark text pixels in the rows around the tick
        labels = image[row - 6:row + 7, 10:round(f.left) - 6]
        assert labels.min() < 120, f"no label at 1e{decade}"


def test_values_that_a_log_axis_cannot_show_are_left_out():
    a = Series("a", [0, 1, 2, 3], [0.5, 0.0, math.nan, 0.05], RED)
    f = frame([a], 700, 420)
    assert (f.log_min, f.log_max) == pytest.approx((math.log10(0.05) - 0.05, math.log10(0.5) + 0.05))
    image = _pixels(semilog_png([a], "t", "x", "y"))
    for x, y in ((0, 0.5), (3, 0.05)):
        col, row = f.pixel(x, y)
        assert _near(image[round(row), round(col)], RED)
    # no series at all (every run failed): an empty, framed chart, not an error
    assert _pixels(semilog_png([], "t", "x", "y")).shape == (420, 700, 3)


def test_the_legend_lists_at_most_its_rows_in_the_points_colours():
    n = LEGEND_ROWS + 3
    series = [Series(f"p{i}", [0, 1], [1.0, 0.1 * (i + 1)], tuple(point_color(i, n))) for i in range(n)]
    image = _pixels(semilog_png(series, "t", "x", "y"))
    # the legend sits in the box's upper right: each listed series' swatch colour appears there
    corner = image[30:260, 450:700].reshape(-1, 3)
    for s in series[:LEGEND_ROWS]:
        assert np.any(np.all(np.abs(corner - np.asarray(s.color)) <= 12, axis=1)), s.label


def test_the_points_colours_are_the_recordings():
    """sweep.png and sweep.rrd colour a point alike: cosim.log takes its colours from cosim.chart."""
    from cosim import log

    assert log.point_color is point_color
    assert point_color(0, 3) == [229, 25, 25]
    assert point_color(1, 3, light=True) != point_color(1, 3)


def _markers_intact(series, f, image):
    for s in series:
        for x, y in zip(s.x, s.y):
            col, row = f.pixel(x, y)
            assert _near(image[round(row), round(col)], s.color), (s.label, x, y)


def test_the_legend_covers_no_data_a_free_corner_or_beside_the_plot():
    """matplotlib's 'best' legend, in kind: the first corner that no line or marker crosses (upper
    right first); with none free, the plot narrows and the legend stands beside it."""
    falling = Series("falling", [0, 1, 2, 3, 4, 5], [1.0, 0.5, 0.2, 0.1, 0.05, 0.02], RED)
    image = _pixels(semilog_png([falling], "t", "x", "y"))
    f = frame([falling], 700, 420)
    _markers_intact([falling], f, image)
    # the upper right is free (the line falls from the upper left): the legend's swatch is there
    swatch = image[round(f.top):round(f.top) + 30, round(f.right) - 120:round(f.right)]
    assert np.any(np.all(np.abs(swatch.reshape(-1, 3) - np.asarray(RED)) <= 12, axis=1))

    # lines along the top and the bottom of the box, from edge to edge: no corner is free
    top = Series("top", [0, 1, 2, 3, 4, 5], [1.0] * 6, RED)
    bottom = Series("bottom", [0, 1, 2, 3, 4, 5], [1e-3] * 6, BLUE)
    image = _pixels(semilog_png([top, bottom], "t", "x", "y"))
    wide = frame([top, bottom], 700, 420)
    narrowed = [f for f in (frame([top, bottom], 700, 420, right=r) for r in range(300, 690))
                if _markers_all_at(image, [top, bottom], f)]
    assert narrowed, "the markers are where a narrowed frame puts them"
    assert all(f.right < wide.right for f in narrowed)
    # the legend stands beside the plot box: its swatches lie right of the last marker
    last = max(f.pixel(5, 1.0)[0] for f in narrowed)
    beside = image[:, round(last) + 15:]
    for s in (top, bottom):
        assert np.any(np.all(np.abs(beside.reshape(-1, 3) - np.asarray(s.color)) <= 12, axis=1)), s.label


def _markers_all_at(image, series, f) -> bool:
    return all(_near(image[round(f.pixel(x, y)[1]), round(f.pixel(x, y)[0])], s.color)
               for s in series for x, y in zip(s.x, s.y))
