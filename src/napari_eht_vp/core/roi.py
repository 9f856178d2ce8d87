"""Regions of interest (ROI): polygons around the tissue, masks, bounding boxes and an
automatic ROI suggestion.

An ROI is a polygon ``(K, 2)`` of vertices ``[y, x]`` in px (napari Shapes convention).
A rectangle may also be given by two opposite corners ``[[y0, x0], [y1, x1]]``
(``(2, 2)``); :func:`as_polygon` expands it to four vertices.

:func:`suggest_roi` proposes the tissue region from the video itself: the tissue is the
part of the field of view that *moves and is textured*, so it combines the temporal
standard deviation of the frames (motion of texture) with the local spatial contrast of
the mean projection (texture), thresholds the combination with Otsu's method, cleans it with
morphological opening/closing, keeps the connected component that lies between the pillars
(or the largest one), smooths its outline and simplifies it to a polygon with
``cv2.approxPolyDP``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError

__all__ = [
    "as_polygon", "check_roi", "roi_mask", "roi_bbox", "points_in_roi",
    "signed_distance_to_polygon", "polygon_area", "suggest_roi", "expand_bbox",
]


def as_polygon(roi) -> np.ndarray:
    """ROI as a float ``(K, 2)`` polygon ``[y, x]`` px.

    Accepts a polygon (K >= 3 vertices) or a rectangle given by two opposite corners.
    Raises :class:`InputError` for anything else (wrong shape, NaNs, zero area).
    """
    try:
        p = np.asarray(roi, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"ROI: expected a list of [y, x] vertices in px, got {roi!r}.") from exc
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"ROI: expected an array of [y, x] vertices with shape (K, 2), got shape {p.shape}.")
    if not np.all(np.isfinite(p)):
        raise InputError("ROI: vertices contain NaN or infinite values.")
    if p.shape[0] == 2:
        (y0, x0), (y1, x1) = p
        p = np.array([[y0, x0], [y0, x1], [y1, x1], [y1, x0]], dtype=float)
    if p.shape[0] < 3:
        raise InputError(f"ROI: a polygon needs at least 3 vertices (or 2 opposite rectangle corners), got {p.shape[0]}.")
    if polygon_area(p) < 1.0:
        raise InputError("ROI: the polygon has (almost) zero area; draw it around the tissue.")
    return p


def polygon_area(poly_yx) -> float:
    """Unsigned area (px²) of a polygon ``(K, 2)`` [y, x] (shoelace formula)."""
    p = np.asarray(poly_yx, float)
    y, x = p[:, 0], p[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def check_roi(roi, shape_yx) -> np.ndarray:
    """Validate an ROI against an image of shape ``(Y, X)``; return it as a polygon.

    The ROI may extend past the image border (only its part inside the image is used), but
    it must overlap the image by at least 1 px²; otherwise :class:`InputError`.
    """
    p = as_polygon(roi)
    Y, X = int(shape_yx[0]), int(shape_yx[1])
    ymin, xmin = p.min(0)
    ymax, xmax = p.max(0)
    if ymax < 0 or xmax < 0 or ymin > Y - 1 or xmin > X - 1:
        raise InputError(
            f"ROI lies outside the image (ROI spans y {ymin:.0f}..{ymax:.0f}, x {xmin:.0f}..{xmax:.0f} px; "
            f"image is {Y} x {X} px). Draw the ROI on the tissue in this video."
        )
    if roi_mask(p, (Y, X)).sum() < 1:
        raise InputError("ROI does not cover any pixel of the image; draw it on the tissue.")
    return p


def roi_mask(roi, shape_yx) -> np.ndarray:
    """Boolean mask ``(Y, X)`` of the pixels whose centres lie inside the ROI polygon."""
    from matplotlib.path import Path as MplPath

    p = as_polygon(roi)
    Y, X = int(shape_yx[0]), int(shape_yx[1])
    ymin, xmin = np.floor(np.clip(p.min(0), 0, None)).astype(int)
    ymax = int(min(np.ceil(p[:, 0].max()), Y - 1))
    xmax = int(min(np.ceil(p[:, 1].max()), X - 1))
    mask = np.zeros((Y, X), bool)
    if ymax < ymin or xmax < xmin:
        return mask
    yy, xx = np.mgrid[ymin:ymax + 1, xmin:xmax + 1]
    inside = MplPath(p[:, ::-1]).contains_points(np.column_stack([xx.ravel(), yy.ravel()]), radius=1e-9)
    mask[ymin:ymax + 1, xmin:xmax + 1] = inside.reshape(yy.shape)
    return mask


def signed_distance_to_polygon(points_yx, roi) -> np.ndarray:
    """Signed distance (px) of points to the polygon outline: > 0 inside, < 0 outside."""
    import cv2

    p = as_polygon(roi)
    contour = p[:, ::-1].astype(np.float32).reshape(-1, 1, 2)
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    return np.array([cv2.pointPolygonTest(contour, (float(x), float(y)), True) for y, x in pts])


def points_in_roi(points_yx, roi, inset_px: float = 0.0) -> np.ndarray:
    """Boolean (N,) mask of the points inside the ROI and at least ``inset_px`` from its edge."""
    d = signed_distance_to_polygon(points_yx, roi)
    return d >= max(float(inset_px), 0.0) if inset_px > 0 else d >= 0


def expand_bbox(bbox, margin_px: int, shape_yx) -> tuple[int, int, int, int]:
    """Grow a half-open bbox ``(y0, y1, x0, x1)`` by ``margin_px`` and clip it to the image."""
    y0, y1, x0, x1 = (int(v) for v in bbox)
    m = int(max(margin_px, 0))
    Y, X = int(shape_yx[0]), int(shape_yx[1])
    return max(0, y0 - m), min(Y, y1 + m), max(0, x0 - m), min(X, x1 + m)


def roi_bbox(roi_or_points, shape_yx, margin_px: int = 0) -> tuple[int, int, int, int]:
    """Half-open integer bbox ``(y0, y1, x0, x1)`` px enclosing the polygon or points, grown by
    ``margin_px`` and clipped to an image of shape ``(Y, X)``."""
    p = np.asarray(roi_or_points, float).reshape(-1, 2)
    y0, x0 = np.floor(p.min(0)).astype(int)
    y1, x1 = np.ceil(p.max(0)).astype(int) + 1
    out = expand_bbox((y0, y1, x0, x1), margin_px, shape_yx)
    if out[1] <= out[0] or out[3] <= out[2]:
        raise InputError(f"The region y {y0}..{y1}, x {x0}..{x1} px lies outside the {shape_yx[0]} x {shape_yx[1]} px image.")
    return out


# -- automatic suggestion ---------------------------------------------------------------------

def _frame_stack(frames, max_frames: int) -> np.ndarray:
    T = len(frames) if not hasattr(frames, "shape") else int(frames.shape[0])
    if T < 1:
        raise InputError("suggest_roi: the video has no frames.")
    idx = np.unique(np.linspace(0, T - 1, min(T, max_frames)).round().astype(int))
    return np.stack([np.asarray(frames[int(i)], dtype=np.float32) for i in idx])


def _otsu(values: np.ndarray) -> float:
    from skimage.filters import threshold_otsu

    v = values[np.isfinite(values)]
    if v.size == 0 or np.ptp(v) == 0:
        return float(v.max()) if v.size else 0.0
    return float(threshold_otsu(v))


def _normalise(img: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(img, [1.0, 99.5])
    if hi <= lo:
        return np.zeros_like(img)
    return np.clip((img - lo) / (hi - lo), 0.0, 1.0)


def suggest_roi(
    frames,
    pillars: dict | None = None,
    *,
    max_frames: int = 60,
    smooth_px: float | None = None,
    simplify_px: float | None = None,
    exclude_pillars_px: float | None = None,
) -> np.ndarray:
    """Suggest the tissue ROI polygon ``(K, 2)`` [y, x] px from the video.

    Parameters
    ----------
    frames : (T, Y, X) array-like (read frame by frame; at most ``max_frames`` evenly spaced
        frames are used).
    pillars : optional ``{"left": [[y, x], ...], "right": [[y, x], ...]}`` px. When given, the
        ROI is restricted to the tissue *between* the pillars: the component crossing the
        segment between the pillar centres is kept and everything beyond the pillar centres
        along the axis (plus ``exclude_pillars_px``, default 15 % of the pillar distance) is
        cut off.
    smooth_px : Gaussian smoothing (px) of the feature map; default ≈ 1 % of the image size.
    simplify_px : tolerance (px) of ``cv2.approxPolyDP``; default 1.5 px.

    Returns
    -------
    polygon (K, 2) [y, x] px. Raises :class:`InputError` when nothing tissue-like is found.
    """
    import cv2

    stack = _frame_stack(frames, max_frames)
    T, Y, X = stack.shape
    size = float(min(Y, X))
    sigma = float(smooth_px) if smooth_px is not None else max(2.0, 0.01 * size)
    mean = stack.mean(0)
    # texture: local standard deviation of the mean projection
    m1 = ndi.gaussian_filter(mean, sigma)
    m2 = ndi.gaussian_filter(mean * mean, sigma)
    texture = np.sqrt(np.clip(m2 - m1 * m1, 0, None))
    feature = _normalise(texture)
    if T >= 3:
        tstd = ndi.gaussian_filter(stack.std(0), sigma)
        tn = _normalise(tstd)
        # motion dominates when the recording moves; texture alone otherwise
        feature = 0.65 * tn + 0.35 * feature if np.ptp(tstd) > 0 else feature
    feature = ndi.gaussian_filter(feature, sigma)
    thr = _otsu(feature)
    mask = feature > thr
    r = max(1, int(round(sigma)))
    se = ndi.generate_binary_structure(2, 1)
    mask = ndi.binary_opening(mask, se, iterations=r)
    mask = ndi.binary_closing(mask, se, iterations=2 * r)
    mask = ndi.binary_fill_holes(mask)

    if pillars is not None:
        left = np.asarray(pillars["left"], float).reshape(-1, 2).mean(0)
        right = np.asarray(pillars["right"], float).reshape(-1, 2).mean(0)
        d = right - left
        dist = float(np.hypot(*d))
        if dist == 0:
            raise InputError("suggest_roi: the left and right pillar points coincide.")
        axis = d / dist
        excl = float(exclude_pillars_px) if exclude_pillars_px is not None else 0.15 * dist
        yy, xx = np.mgrid[0:Y, 0:X]
        s = (yy - left[0]) * axis[0] + (xx - left[1]) * axis[1]
        mask &= (s >= excl) & (s <= dist - excl)
    labels, n = ndi.label(mask)
    if n == 0:
        raise InputError("suggest_roi: found no moving/textured region; draw the ROI by hand.")
    sizes = ndi.sum(mask, labels, index=np.arange(1, n + 1))
    keep = int(np.argmax(sizes)) + 1
    if pillars is not None:
        # prefer the component crossing the pillar-to-pillar segment
        ts = np.linspace(0.0, 1.0, 200)
        seg = left[None] + ts[:, None] * d[None]
        iy = np.clip(seg[:, 0].round().astype(int), 0, Y - 1)
        ix = np.clip(seg[:, 1].round().astype(int), 0, X - 1)
        hit = labels[iy, ix]
        hit = hit[hit > 0]
        if hit.size:
            cand = np.unique(hit)
            keep = int(cand[np.argmax(sizes[cand - 1])])
    comp = labels == keep
    # smooth the outline
    comp = ndi.gaussian_filter(comp.astype(np.float32), sigma) > 0.5
    if not comp.any():
        raise InputError("suggest_roi: the tissue region vanished after smoothing; draw the ROI by hand.")
    contours, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)
    eps = float(simplify_px) if simplify_px is not None else 1.5
    c = cv2.approxPolyDP(c, eps, True).reshape(-1, 2).astype(float)
    poly = c[:, ::-1]  # (x, y) -> (y, x)
    if poly.shape[0] < 3 or polygon_area(poly) < 16:
        raise InputError("suggest_roi: the suggested region is too small; draw the ROI by hand.")
    return poly
