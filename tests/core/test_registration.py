"""core.registration: the compiled spline prefilter and the patch solver against known shifts."""

import numpy as np
import pytest
from scipy import ndimage as ndi

from napari_eht_vp.core.registration import (PatchRegistration, central_gradient, gaussian_smooth,
                                             spline_coefficients,
                                             spline_coefficients_in_boxes, spline_sample)


@pytest.mark.parametrize("shape", [(1, 9), (9, 1), (2, 2), (3, 5), (40, 33), (90, 120), (64, 552), (552, 64)])
def test_spline_coefficients_are_scipys(shape):
    """The same coefficients as scipy.ndimage.spline_filter (cubic, mirror), short lines (exact
    mirror start) and long ones (truncated start), incl. the 538–566 px lines where scipy slows."""
    a = np.random.default_rng(sum(shape)).random(shape) * 4000.0
    ref = ndi.spline_filter(a, order=3, mode="mirror")
    got = spline_coefficients(a)
    assert got.shape == a.shape and got.dtype == np.float64
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    # interpolating with them reproduces the samples (what a prefilter is for)
    yy, xx = np.mgrid[:shape[0], :shape[1]].astype(float)
    back = ndi.map_coordinates(got, [yy, xx], order=3, prefilter=False, mode="mirror")
    np.testing.assert_allclose(back, a, atol=1e-9 * 4000.0)


@pytest.mark.parametrize("sigma", [0.1, 0.6, 1.0, 2.3])
@pytest.mark.parametrize("shape", [(3, 5), (12, 9), (90, 120), (56, 128)])
def test_gaussian_smooth_is_scipys(shape, sigma):
    a = np.random.default_rng(7).random(shape) * 4000.0
    ref = ndi.gaussian_filter(a, sigma)
    np.testing.assert_allclose(gaussian_smooth(a, sigma), ref, rtol=0, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("shape", [(2, 2), (2, 7), (7, 2), (90, 120)])
def test_central_gradient_is_numpys_bit_for_bit(shape):
    a = np.random.default_rng(5).random(shape) * 4000.0
    gy, gx = central_gradient(a)
    ey, ex = np.gradient(a)
    assert np.array_equal(gy, ey) and np.array_equal(gx, ex)
    # into reused buffers (PatchRegistration keeps them between frames): the same values
    bufs = (np.full(shape, np.nan), np.full(shape, np.nan))
    got = central_gradient(a * 2.0, out=bufs)
    assert got[0] is bufs[0] and np.array_equal(bufs[0], 2.0 * ey) and np.array_equal(bufs[1], 2.0 * ex)
    coef = spline_coefficients(a, out=np.full(shape, np.nan))
    assert np.array_equal(coef, spline_coefficients(a))


def test_coefficients_in_boxes_and_sampling_are_the_full_frames():
    """Crops (at the border and inside, touching or not) give the full frame's smoothed spline
    coefficients inside their boxes, and sampling them is map_coordinates."""
    a = np.random.default_rng(3).random((150, 260)) * 4000.0
    full = spline_coefficients(gaussian_smooth(a, 1.0))
    inner = np.array([[0, 30, 0, 70], [40, 75, 100, 180], [120, 150, 200, 260], [60, 64, 10, 11]])
    outer = np.clip(inner + np.array([-24, 24, -24, 24]), 0, [150, 150, 260, 260])
    got = spline_coefficients_in_boxes(a, outer, inner, 1.0, out=np.full(a.shape, np.nan))
    inside = np.zeros(a.shape, bool)
    for y0, y1, x0, x1 in inner:
        inside[y0:y1, x0:x1] = True
    np.testing.assert_allclose(got[inside], full[inside], rtol=0, atol=1e-10 * np.abs(full).max())
    assert np.isnan(got[~inside]).all()  # nothing written outside the boxes
    pts = np.random.default_rng(4).uniform([2, 2], [147, 257], (500, 2))
    ref = ndi.map_coordinates(full, pts.T, order=3, prefilter=False, mode="nearest")
    np.testing.assert_allclose(spline_sample(full, pts), ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_patch_registration_recovers_a_known_subpixel_shift():
    rng = np.random.default_rng(4)
    ref = ndi.gaussian_filter(rng.random((120, 160)), 2.0) * 1000.0
    shift = (0.37, -0.61)
    moved = ndi.shift(ref, shift, order=3, mode="mirror")  # content moves by +shift
    reg = PatchRegistration(ref, [[40.0, 50.0], [70.0, 100.0], [60.0, 80.0]], 12.0, model="translation")
    res = reg(moved)
    assert res.ok.all()
    np.testing.assert_allclose(res.shift_px, np.tile(shift, (3, 1)), atol=0.01)
