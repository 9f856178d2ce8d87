"""Virtual-particle grid (core/particles.py)."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.particles import GridParams, ParticleGrid, make_grid
from napari_eht_vp.core.roi import signed_distance_to_polygon

RECT = [[100, 50], [220, 50], [220, 450], [100, 450]]


def _rotated_rect(centre, length, width, angle):
    a = np.array([np.sin(angle), np.cos(angle)])
    q = np.array([a[1], -a[0]])
    c = np.asarray(centre, float)
    return np.array([c - length / 2 * a - width / 2 * q, c + length / 2 * a - width / 2 * q,
                     c + length / 2 * a + width / 2 * q, c - length / 2 * a + width / 2 * q]), a, q


def test_rows_cols_grid_fills_rectangle_with_inset():
    g = make_grid(RECT, (0.0, 1.0), GridParams(rows=5, cols=20, inset_px=5), shape_yx=(300, 500))
    assert len(g) == 100 and g.n_rows == 5 and g.n_cols == 20
    assert sorted(set(g.row)) == list(range(5)) and sorted(set(g.col)) == list(range(20))
    np.testing.assert_array_equal(g.track_id, np.arange(100))
    d = signed_distance_to_polygon(g.positions_px, RECT)
    assert d.min() >= 5 - 0.6  # inset (pixel-grid distance transform, ≤ 0.5 px discretisation)
    # evenly spaced columns along x spanning the inset rectangle, rows along y
    xs = g.positions_px[g.row == 0, 1]
    assert xs.min() == pytest.approx(55, abs=1) and xs.max() == pytest.approx(445, abs=1)
    np.testing.assert_allclose(np.diff(xs), np.diff(xs).mean(), atol=1e-6)
    ys = g.positions_px[g.col == 3, 0]
    assert ys.min() == pytest.approx(105, abs=1) and ys.max() == pytest.approx(215, abs=1)


def test_grid_rotates_with_a_tilted_axis():
    poly, a, q = _rotated_rect((200, 250), 300, 80, np.deg2rad(20))
    g = make_grid(poly, a, GridParams(rows=4, cols=10, inset_px=4), shape_yx=(400, 500))
    assert len(g) == 40
    s = g.positions_px @ a
    n = g.positions_px @ q
    for j in range(10):  # a column is a line perpendicular to the axis
        assert np.ptp(s[g.col == j]) < 1e-6
    for i in range(4):   # a row is parallel to the axis (rectangle: constant width)
        assert np.ptp(n[g.row == i]) < 1.0
    assert np.all(np.diff([s[g.col == j][0] for j in range(10)]) > 0)  # col 0 nearest the left pillar


def test_axis_from_pillar_points():
    g1 = make_grid(RECT, ((160, 0), (160, 500)), GridParams(rows=3, cols=5), shape_yx=(300, 500))
    g2 = make_grid(RECT, (0, 1), GridParams(rows=3, cols=5), shape_yx=(300, 500))
    np.testing.assert_allclose(g1.positions_px, g2.positions_px)


def test_conforming_grid_follows_a_narrowing_tissue():
    # hourglass: wide ends, narrow middle
    x = np.linspace(50, 450, 41)
    half = 20 + 40 * ((x - 250) / 200) ** 2
    poly = np.concatenate([np.column_stack([150 - half, x]), np.column_stack([150 + half, x])[::-1]])
    g = make_grid(poly, (0, 1), GridParams(rows=5, cols=11, inset_px=3), shape_yx=(300, 500))
    assert len(g) == 55
    d = signed_distance_to_polygon(g.positions_px, poly)
    assert d.min() >= 3 - 0.6
    width = [np.ptp(g.positions_px[g.col == j, 0]) for j in range(11)]
    assert width[5] < 0.6 * width[0]


def test_spacing_layout_needs_pixel_size_and_has_lattice_spacing():
    with pytest.raises(MetadataError, match="--pixel-size"):
        make_grid(RECT, (0, 1), GridParams(spacing_um=20.0), shape_yx=(300, 500))
    g = make_grid(RECT, (0, 1), GridParams(spacing_um=20.0, inset_px=5), pixel_size_um=2.0, shape_yx=(300, 500))
    h = 10.0
    p = g.positions_px
    # neighbours in the same row are one spacing apart
    for i in set(g.row):
        xs = np.sort(p[g.row == i, 1])
        np.testing.assert_allclose(np.diff(xs), h, atol=1e-6)
    assert g.n_rows == 11 and g.n_cols >= 38
    assert signed_distance_to_polygon(p, RECT).min() >= 5 - 0.6


@pytest.mark.parametrize("params", [GridParams(rows=0, cols=5), GridParams(rows=5, cols=0),
                                    GridParams(rows=None, cols=5), GridParams(rows=2.5, cols=4),
                                    GridParams(spacing_um=-1.0), GridParams(inset_px=-1)])
def test_bad_grid_params(params):
    with pytest.raises(InputError):
        make_grid(RECT, (0, 1), params, pixel_size_um=1.0, shape_yx=(300, 500))


def test_roi_too_small_or_outside():
    with pytest.raises(InputError, match="too small"):
        make_grid([[10, 10], [18, 10], [18, 200], [10, 200]], (0, 1), GridParams(inset_px=5), shape_yx=(100, 300))
    with pytest.raises(InputError, match="too small"):
        make_grid([[10, 10], [60, 10], [60, 25], [10, 25]], (0, 1), GridParams(rows=3, cols=20, inset_px=2),
                  shape_yx=(100, 300))
    with pytest.raises(InputError, match="outside the image"):
        make_grid([[500, 500], [600, 500], [600, 700]], (0, 1), GridParams(), shape_yx=(100, 300))


def test_grid_round_trips_as_dict():
    g = make_grid(RECT, (0, 1), GridParams(rows=2, cols=3), shape_yx=(300, 500))
    g2 = ParticleGrid.from_dict(g.to_dict())
    np.testing.assert_allclose(g2.positions_px, g.positions_px)
    np.testing.assert_array_equal(g2.col, g.col)
    assert g2.params == g.params
