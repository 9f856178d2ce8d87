"""ROI polygons, masks and the automatic ROI suggestion (core/roi.py)."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.roi import (as_polygon, check_roi, points_in_roi, polygon_area, roi_bbox, roi_mask,
                                    signed_distance_to_polygon, suggest_roi)
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch


def test_rectangle_corners_expand_to_polygon_and_mask_area():
    p = as_polygon([[10, 20], [40, 120]])
    assert p.shape == (4, 2)
    assert polygon_area(p) == pytest.approx(30 * 100)
    m = roi_mask(p, (100, 200))
    # pixel centres inside [10, 40] x [20, 120] (boundary included)
    assert abs(int(m.sum()) - 31 * 101) <= 31 + 101
    assert m[25, 70] and not m[5, 70] and not m[25, 150]


def test_signed_distance_and_inset():
    p = as_polygon([[0, 0], [100, 100]])
    d = signed_distance_to_polygon([[50, 50], [50, 3], [50, -4]], p)
    np.testing.assert_allclose(d, [50, 3, -4], atol=1e-6)
    np.testing.assert_array_equal(points_in_roi([[50, 50], [50, 3]], p, inset_px=5), [True, False])


@pytest.mark.parametrize("bad", [[[1, 2]], [[1, 2, 3], [4, 5, 6]], [[0, 0], [0, 0], [0, 0]], [[np.nan, 1], [2, 3], [4, 5]]])
def test_bad_polygons_raise(bad):
    with pytest.raises(InputError):
        as_polygon(bad)


def test_roi_outside_image_raises():
    with pytest.raises(InputError, match="outside the image"):
        check_roi([[300, 300], [400, 300], [400, 400]], (200, 250))
    # partly outside is fine
    p = check_roi([[-10, -10], [50, -10], [50, 50], [-10, 50]], (100, 100))
    assert p.shape == (4, 2)


def test_roi_bbox_clipped_with_margin():
    assert roi_bbox([[10, 20], [30, 60]], (100, 70), margin_px=16) == (0, 47, 4, 70)


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


@pytest.mark.parametrize("seed,peak,noise", [(1, 3.0, 0.0), (2, 1.0, 0.01)])
def test_suggest_roi_matches_synthetic_tissue(seed, peak, noise):
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=30, fps=100.0, noise_sigma=noise, seed=seed)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    rec = generate(sp, AnalyticContraction(sp, peak_displacement_px=peak, twitch=tw))
    tissue = sp.tissue_mask()
    # without pillars: the whole tissue (wrapped around the pillars)
    m = roi_mask(suggest_roi(rec.frames), sp.shape_yx)
    assert _iou(m, tissue) >= 0.8
    # with pillars: the tissue between the pillar tops
    between = roi_mask(sp.roi_polygon(), sp.shape_yx) & tissue
    poly = suggest_roi(rec.frames, pillars=sp.pillar_points())
    m2 = roi_mask(poly, sp.shape_yx)
    assert _iou(m2, between) >= 0.9
    assert 4 <= len(poly) <= 60


def test_suggest_roi_blank_video_raises():
    with pytest.raises(InputError):
        suggest_roi(np.zeros((5, 64, 64), np.float32))
