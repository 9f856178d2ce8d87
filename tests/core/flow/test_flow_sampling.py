import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import bbox_from_points, sample_flow


def _field(y, x):
    return np.sin(y / 7.0) + 0.3 * np.cos(x / 5.0), 0.02 * x * y / 10 + np.cos((x + y) / 9.0)


def test_bicubic_and_bilinear_sampling():
    H, W = 40, 60
    y, x = np.mgrid[0:H, 0:W].astype(float)
    flow = np.stack(_field(y, x), -1).astype(np.float32)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(5, H - 6, 200), rng.uniform(5, W - 6, 200)])
    truth = np.column_stack(_field(pts[:, 0], pts[:, 1]))
    e3 = np.abs(sample_flow(flow, pts, order=3) - truth).max()
    e1 = np.abs(sample_flow(flow, pts, order=1) - truth).max()
    print(f"max sampling error: bicubic {e3:.2e}, bilinear {e1:.2e}")
    assert e3 < 2e-3 < e1 < 2e-2
    # exact at pixel centres, (dy, dx) order kept
    np.testing.assert_allclose(sample_flow(flow, [[3, 4]], order=3)[0], flow[3, 4], atol=1e-5)
    # points outside take the border value
    np.testing.assert_allclose(sample_flow(flow, [[-5, 4]], order=1)[0], flow[0, 4], atol=1e-6)
    assert sample_flow(flow, np.zeros((0, 2))).shape == (0, 2)


def test_sampling_validation():
    flow = np.zeros((10, 10, 2), np.float32)
    with pytest.raises(InputError):
        sample_flow(flow, [[1, 2]], order=2)
    with pytest.raises(InputError):
        sample_flow(flow[..., 0], [[1, 2]])
    with pytest.raises(InputError):
        sample_flow(flow, [[np.nan, 2]])
    with pytest.raises(InputError):
        sample_flow(flow, np.zeros((3, 3)))


def test_bbox_from_points():
    poly = np.array([[20.2, 30.0], [60.7, 30.0], [60.7, 200.1], [20.2, 200.1]])
    assert bbox_from_points(poly, (100, 210), 16) == (4, 78, 14, 210)
    assert bbox_from_points(poly, (100, 300), 0) == (20, 62, 30, 202)
    with pytest.raises(InputError):
        bbox_from_points(np.zeros((0, 2)), (100, 100))
    with pytest.raises(InputError):
        bbox_from_points([[500, 500]], (100, 100), 2)
