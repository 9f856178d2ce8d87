"""Sub-pixel sampling of flow fields and ROI bounding boxes."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..errors import InputError


def sample_flow(flow, points_yx, order: int = 3) -> np.ndarray:
    """Flow (dy, dx) px at sub-pixel points.

    Parameters
    ----------
    flow : (H, W, 2) array
        Flow field (channel 0 = dy, 1 = dx, px).
    points_yx : (N, 2) array
        Points (y, x) in px **in the flow's (bbox) coordinates**.
    order : int
        3 = cubic spline (bicubic, exact at pixel centres, C² smooth), 1 = bilinear.
        Points outside the field take the value of the nearest border pixel.

    Returns
    -------
    (N, 2) float64 array (dy, dx) px.
    """
    f = np.asarray(flow)
    if f.ndim != 3 or f.shape[2] != 2:
        raise InputError(f"sample_flow: flow must have shape (H, W, 2), got {f.shape}.")
    if order not in (1, 3):
        raise InputError(f"sample_flow: order must be 1 (bilinear) or 3 (bicubic), got {order!r}.")
    pts = np.asarray(points_yx, dtype=np.float64)
    if pts.ndim == 1 and pts.size == 2:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"sample_flow: points_yx must have shape (N, 2), got {pts.shape}.")
    if not np.isfinite(pts).all():
        raise InputError("sample_flow: points_yx contains NaN or infinite coordinates.")
    out = np.empty((pts.shape[0], 2), dtype=np.float64)
    if pts.shape[0] == 0:
        return out
    coords = pts.T
    for c in range(2):
        out[:, c] = ndimage.map_coordinates(np.asarray(f[..., c], dtype=np.float64), coords, order=order,
                                            mode="nearest", prefilter=order > 1)
    return out


def bbox_from_points(points_yx, shape_yx, margin_px: int = 16) -> tuple[int, int, int, int]:
    """Bounding box (y0, y1, x0, x1), half-open px, of ``points_yx`` plus ``margin_px``,
    clipped to an image of shape ``shape_yx``."""
    pts = np.asarray(points_yx, dtype=float).reshape(-1, 2)
    if pts.size == 0 or not np.isfinite(pts).all():
        raise InputError("bbox_from_points: need at least one finite (y, x) point (e.g. the ROI polygon).")
    H, W = int(shape_yx[0]), int(shape_yx[1])
    m = int(margin_px)
    y0 = max(0, int(np.floor(pts[:, 0].min())) - m)
    x0 = max(0, int(np.floor(pts[:, 1].min())) - m)
    y1 = min(H, int(np.ceil(pts[:, 0].max())) + 1 + m)
    x1 = min(W, int(np.ceil(pts[:, 1].max())) + 1 + m)
    if y1 - y0 < 4 or x1 - x0 < 4:
        raise InputError(f"The bounding box {(y0, y1, x0, x1)} of the ROI is smaller than 4 px or lies "
                         f"outside the {H}×{W} image; draw the ROI inside the image.")
    return y0, y1, x0, x1


def check_bbox(bbox, shape_yx) -> tuple[int, int, int, int]:
    """Validate a (y0, y1, x0, x1) half-open box against an image shape; None = full image."""
    H, W = int(shape_yx[0]), int(shape_yx[1])
    if bbox is None:
        return 0, H, 0, W
    try:
        y0, y1, x0, x1 = (int(v) for v in bbox)
    except (TypeError, ValueError):
        raise InputError(f"bbox must be (y0, y1, x0, x1) integers (px), got {bbox!r}.") from None
    if not (0 <= y0 < y1 <= H and 0 <= x0 < x1 <= W) or y1 - y0 < 4 or x1 - x0 < 4:
        raise InputError(f"bbox {(y0, y1, x0, x1)} is invalid for frames of {H}×{W} px: need "
                         "0 ≤ y0 < y1 ≤ H, 0 ≤ x0 < x1 ≤ W and at least 4 px per side.")
    return y0, y1, x0, x1
