"""Plane geometry shared by every stage: bounding boxes, the tissue axis, discs, the pillar edge.

Conventions (see :mod:`napari_eht_vp.core.tracks`): points are ``[y, x]`` px; a bounding box
``(y0, y1, x0, x1)`` is half-open integer px; the tissue axis ``axis_yx`` is the unit vector
from the left to the right pillar and ``perpendicular(axis) = (axis_x, −axis_y)``.

This module imports nothing from the rest of the package except :mod:`.errors`, so that every
other module may use it.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = [
    "axis_from_points", "perpendicular", "resolve_axis", "principal_axis",
    "expand_bbox", "roi_bbox", "bbox_from_points", "check_bbox", "crop_box",
    "disc_offsets", "disc_points", "estimate_pillar_radius",
]


# -- axis ---------------------------------------------------------------------------------------

def axis_from_points(left_yx, right_yx) -> np.ndarray:
    """Unit vector (y, x) from the left to the right pillar."""
    d = np.asarray(right_yx, float) - np.asarray(left_yx, float)
    n = float(np.hypot(*d))
    if n == 0:
        raise InputError("The left and right pillar points coincide; the tissue axis is undefined.", param="pillars")
    return d / n


def perpendicular(axis_yx) -> np.ndarray:
    """The perpendicular unit vector ``(axis_x, −axis_y)`` (+y for an axis pointing to +x)."""
    a = np.asarray(axis_yx, float)
    return np.array([a[1], -a[0]])


def resolve_axis(axis_or_pillars) -> np.ndarray:
    """Unit tissue axis from a (2,) vector or a pair of points ``(left_yx, right_yx)``."""
    a = np.asarray(axis_or_pillars, float)
    if a.shape == (2,):
        n = float(np.hypot(*a))
        if not np.isfinite(n) or n == 0:
            raise InputError("The tissue axis vector is zero or not finite.")
        return a / n
    if a.shape == (2, 2):
        return axis_from_points(a[0], a[1])
    raise InputError(f"Tissue axis: expected a (2,) unit vector or two points (left, right), got shape {a.shape}.")


def principal_axis(points_yx) -> np.ndarray:
    """Long axis (unit (y, x)) of a point set or polygon from its second moments, pointing to +x."""
    p = np.asarray(points_yx, float).reshape(-1, 2)
    c = p - p.mean(0)
    w, v = np.linalg.eigh(c.T @ c)
    a = v[:, int(np.argmax(w))]
    if a[1] < 0 or (a[1] == 0 and a[0] < 0):
        a = -a
    return a / np.hypot(*a)


# -- bounding boxes ------------------------------------------------------------------------------

def expand_bbox(bbox, margin_px: int, shape_yx) -> tuple[int, int, int, int]:
    """Grow a half-open bbox ``(y0, y1, x0, x1)`` by ``margin_px`` and clip it to the image."""
    y0, y1, x0, x1 = (int(v) for v in bbox)
    m = int(max(margin_px, 0))
    Y, X = int(shape_yx[0]), int(shape_yx[1])
    return max(0, y0 - m), min(Y, y1 + m), max(0, x0 - m), min(X, x1 + m)


def roi_bbox(roi_or_points, shape_yx, margin_px: int = 0, *, min_size_px: int = 1) -> tuple[int, int, int, int]:
    """Half-open integer bbox ``(y0, y1, x0, x1)`` px enclosing the polygon or points, grown by
    ``margin_px`` and clipped to an image of shape ``(Y, X)``.

    Raises :class:`InputError` when no finite point is given or the clipped box is thinner than
    ``min_size_px`` (e.g. the points lie outside the image).
    """
    p = np.asarray(roi_or_points, float).reshape(-1, 2)
    if p.shape[0] == 0 or not np.isfinite(p).all():
        raise InputError("Bounding box: need at least one finite [y, x] point (e.g. the ROI polygon).")
    y0, x0 = np.floor(p.min(0)).astype(int)
    y1, x1 = np.ceil(p.max(0)).astype(int) + 1
    out = expand_bbox((y0, y1, x0, x1), margin_px, shape_yx)
    if out[1] - out[0] < min_size_px or out[3] - out[2] < min_size_px:
        raise InputError(f"The region y {y0}..{y1}, x {x0}..{x1} px (with a {int(margin_px)} px margin) lies "
                         f"outside the {shape_yx[0]} x {shape_yx[1]} px image or is thinner than {min_size_px} px; "
                         "draw the ROI inside the image.", param="roi")
    return out


def bbox_from_points(points_yx, shape_yx, margin_px: int = 16) -> tuple[int, int, int, int]:
    """:func:`roi_bbox` for a flow domain: default margin 16 px, at least 4 px per side."""
    return roi_bbox(points_yx, shape_yx, margin_px, min_size_px=4)


def check_bbox(bbox, shape_yx, min_size_px: int = 4) -> tuple[int, int, int, int]:
    """Validate a (y0, y1, x0, x1) half-open box against an image shape; None = full image."""
    H, W = int(shape_yx[0]), int(shape_yx[1])
    if bbox is None:
        return 0, H, 0, W
    try:
        y0, y1, x0, x1 = (int(v) for v in bbox)
    except (TypeError, ValueError):
        raise InputError(f"bbox must be (y0, y1, x0, x1) integers (px), got {bbox!r}.") from None
    if not (0 <= y0 < y1 <= H and 0 <= x0 < x1 <= W) or y1 - y0 < min_size_px or x1 - x0 < min_size_px:
        raise InputError(f"bbox {(y0, y1, x0, x1)} is invalid for frames of {H}×{W} px: need "
                         f"0 ≤ y0 < y1 ≤ H, 0 ≤ x0 < x1 ≤ W and at least {min_size_px} px per side.")
    return y0, y1, x0, x1


def crop_box(center_yx, radius_px: float, pad_px: float, shape_yx) -> tuple[int, int, int, int]:
    """Half-open bbox of the square of half-side ``ceil(radius) + pad`` around the rounded
    centre, clipped to the image."""
    Y, X = int(shape_yx[0]), int(shape_yx[1])
    r = int(np.ceil(radius_px)) + int(np.ceil(pad_px))
    cy, cx = np.round(np.asarray(center_yx, float)).astype(int)
    return max(0, cy - r), min(Y, cy + r + 1), max(0, cx - r), min(X, cx + r + 1)


# -- discs ---------------------------------------------------------------------------------------

def disc_offsets(radius_px: float) -> np.ndarray:
    """Integer offsets (M, 2) [dy, dx] (float) of the pixels within ``radius_px`` of the origin."""
    r = int(np.ceil(radius_px))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
    keep = oy ** 2 + ox ** 2 <= radius_px ** 2 + 1e-9
    return np.column_stack([oy[keep], ox[keep]]).astype(float)


def disc_points(center_yx, radius_px: float) -> np.ndarray:
    """Integer pixel positions (M, 2) [y, x] within ``radius_px`` of a (sub-pixel) centre."""
    c = np.asarray(center_yx, float)
    r = int(np.ceil(radius_px))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
    cy, cx = np.round(c).astype(int)
    yy, xx = oy + cy, ox + cx
    keep = (yy - c[0]) ** 2 + (xx - c[1]) ** 2 <= radius_px ** 2
    return np.column_stack([yy[keep], xx[keep]]).astype(float)


# -- pillar edge ---------------------------------------------------------------------------------

def estimate_pillar_radius(image, center_yx, max_radius_px: float = 80.0, min_radius_px: float = 4.0) -> float:
    """Radius (px) of the pillar-top edge around ``center_yx``.

    The edge is the radius of the strongest angle-averaged radial intensity gradient
    (|mean over 72 directions of ∂I/∂r|, image smoothed with σ = 1 px) between
    ``min_radius_px`` and ``max_radius_px``.
    """
    from scipy import ndimage as ndi

    img = ndi.gaussian_filter(np.asarray(image, np.float64), 1.0)
    c = np.asarray(center_yx, float)
    Y, X = img.shape
    rmax = float(min(max_radius_px, max(c[0], Y - 1 - c[0], c[1], X - 1 - c[1])))
    if rmax <= min_radius_px + 1:
        return float(max(min_radius_px, rmax))
    r = np.arange(0.0, rmax, 0.5)
    ang = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    yy = c[0] + r[:, None] * np.sin(ang)[None]
    xx = c[1] + r[:, None] * np.cos(ang)[None]
    inside = (yy >= 0) & (yy <= Y - 1) & (xx >= 0) & (xx <= X - 1)
    vals = ndi.map_coordinates(img, [np.clip(yy, 0, Y - 1), np.clip(xx, 0, X - 1)], order=1)
    vals = np.where(inside, vals, np.nan)
    with np.errstate(invalid="ignore"):
        prof = np.nanmean(vals, axis=1)
    prof = np.nan_to_num(prof, nan=float(np.nanmean(prof)))
    g = np.abs(np.gradient(prof, r))
    ok = r >= min_radius_px
    return float(r[ok][np.argmax(g[ok])])
