"""Regions of interest (ROI): polygons around the tissue, masks, bounding boxes and an
automatic ROI suggestion.

An ROI is a polygon ``(K, 2)`` of vertices ``[y, x]`` in px (napari Shapes convention).
A rectangle may also be given by two opposite corners ``[[y0, x0], [y1, x1]]``
(``(2, 2)``); :func:`as_polygon` expands it to four vertices.

:func:`suggest_roi` proposes the tissue region from the video itself (temporal mean
projection, Otsu threshold, morphology, the component between the pillars, smoothing,
``cv2.approxPolyDP``); see its docstring.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError
from .frames import n_frames, sample_frames
from .geometry import estimate_pillar_radius, expand_bbox, roi_bbox

__all__ = [
    "as_polygon", "check_roi", "roi_mask", "roi_bbox", "points_in_roi",
    "signed_distance_to_polygon", "polygon_area", "suggest_roi", "expand_bbox", "clip_half_plane",
]


def as_polygon(roi) -> np.ndarray:
    """ROI as a float ``(K, 2)`` polygon ``[y, x]`` px.

    Accepts a polygon (K >= 3 vertices) or a rectangle given by two opposite corners.
    Raises :class:`InputError` for anything else (wrong shape, NaNs, zero area).
    """
    try:
        p = np.asarray(roi, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"ROI: expected a list of [y, x] vertices in px, got {roi!r}.", param="roi") from exc
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"ROI: expected an array of [y, x] vertices with shape (K, 2), got shape {p.shape}.",
                         param="roi")
    if not np.all(np.isfinite(p)):
        raise InputError("ROI: vertices contain NaN or infinite values.", param="roi")
    if p.shape[0] == 2:
        (y0, x0), (y1, x1) = p
        p = np.array([[y0, x0], [y0, x1], [y1, x1], [y1, x0]], dtype=float)
    if p.shape[0] < 3:
        raise InputError(f"ROI: a polygon needs at least 3 vertices (or 2 opposite rectangle corners), got {p.shape[0]}.",
                         param="roi")
    if polygon_area(p) < 1.0:
        raise InputError("ROI: the polygon has (almost) zero area; draw it around the tissue.", param="roi")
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
            f"image is {Y} x {X} px). Draw the ROI on the tissue in this video.",
            param="roi",
        )
    if roi_mask(p, (Y, X)).sum() < 1:
        raise InputError("ROI does not cover any pixel of the image; draw it on the tissue.", param="roi")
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
    """Exact signed distance (px) of points to the polygon outline: > 0 inside, < 0 outside."""
    from matplotlib.path import Path as MplPath

    p = as_polygon(roi)
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    a = p
    b = np.roll(p, -1, axis=0)
    ab = b - a  # (K, 2)
    ap = pts[:, None, :] - a[None]  # (N, K, 2)
    L2 = np.maximum((ab ** 2).sum(-1), 1e-300)
    t = np.clip((ap * ab[None]).sum(-1) / L2[None], 0.0, 1.0)
    proj = a[None] + t[..., None] * ab[None]
    d = np.sqrt(((pts[:, None, :] - proj) ** 2).sum(-1)).min(axis=1)
    inside = MplPath(p[:, ::-1]).contains_points(pts[:, ::-1])
    return np.where(inside, d, -d)


def points_in_roi(points_yx, roi, inset_px: float = 0.0) -> np.ndarray:
    """Boolean (N,) mask of the points inside the ROI and at least ``inset_px`` from its edge."""
    d = signed_distance_to_polygon(points_yx, roi)
    return d >= max(float(inset_px), 0.0) if inset_px > 0 else d >= 0


def clip_half_plane(poly_yx, origin_yx, normal_yx) -> np.ndarray:
    """The part of a polygon ``(K, 2)`` [y, x] px on the side of the line through ``origin_yx``
    that ``normal_yx`` points to (Sutherland–Hodgman against one half plane); the cut edge lies
    exactly on the line. May return fewer than 3 vertices when nothing is left."""
    p = np.asarray(poly_yx, float).reshape(-1, 2)
    n = np.asarray(normal_yx, float)
    d = (p - np.asarray(origin_yx, float)) @ n
    out = []
    for k in range(len(p)):
        a, b, da, db = p[k], p[(k + 1) % len(p)], d[k], d[(k + 1) % len(p)]
        if da >= 0:
            out.append(a)
        if (da >= 0) != (db >= 0):
            out.append(a + (b - a) * (da / (da - db)))
    return np.asarray(out, float).reshape(-1, 2)


# -- automatic suggestion ---------------------------------------------------------------------

def _otsu(values: np.ndarray) -> float:
    from skimage.filters import threshold_otsu

    v = values[np.isfinite(values)]
    if v.size == 0 or np.ptp(v) == 0:
        return float(v.max()) if v.size else 0.0
    return float(threshold_otsu(v))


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

    Method: in brightfield the tissue differs in brightness from the background (usually
    darker: it absorbs and scatters). The temporal mean of up to ``max_frames`` evenly spaced
    frames is smoothed (Gaussian, ``smooth_px``, default ≈ 1 % of the image size, ≥ 2 px) and
    split into two classes by Otsu's threshold. The tissue class is the one found on the
    middle of the pillar-to-pillar segment (with ``pillars``) or, without pillars, the class
    of the central 20 % of the image (EHT recordings are centred on the tissue). The mask is
    cleaned by a morphological opening and closing, small holes (< 1 % of the image) are
    filled, and the connected component crossing the pillar segment (without pillars: the one
    covering most of the image centre) is kept. Finally the outline is smoothed and simplified
    (``cv2.approxPolyDP``, tolerance ``simplify_px``, default 1.5 px). With pillars the ROI is then
    cut by two straight lines perpendicular to the axis just inside each pillar top (at the
    pillar-top edge radius found by :func:`core.geometry.estimate_pillar_radius` + 4 px, or
    ``exclude_pillars_px`` from the pillar centre), so it covers the tissue *between* the
    pillars and the VP grid's end columns (lines perpendicular to the axis) span its full width.

    Parameters
    ----------
    frames : (T, Y, X) array-like (read frame by frame).
    pillars : optional ``{"left": [[y, x], ...], "right": [[y, x], ...]}`` px.

    Returns
    -------
    polygon (K, 2) [y, x] px. Raises :class:`InputError` when nothing tissue-like is found.
    """
    import cv2

    if n_frames(frames) < 1:
        raise InputError("suggest_roi: the video has no frames.", param="video")
    stack = sample_frames(frames, max_frames)
    T, Y, X = stack.shape
    size = float(min(Y, X))
    sigma = float(smooth_px) if smooth_px is not None else max(2.0, 0.01 * size)
    mean = ndi.gaussian_filter(stack.mean(0), sigma)
    if not np.ptp(mean) > 1e-6 * max(1.0, float(np.abs(mean).max())):
        raise InputError("suggest_roi: the video has no contrast (uniform frames); draw the ROI by hand.",
                         param="roi")
    thr = _otsu(mean)
    dark = mean < thr
    left = right = axis = None
    if pillars is not None:
        left = np.asarray(pillars["left"], float).reshape(-1, 2).mean(0)
        right = np.asarray(pillars["right"], float).reshape(-1, 2).mean(0)
        d = right - left
        dist = float(np.hypot(*d))
        if dist == 0:
            raise InputError("suggest_roi: the left and right pillar points coincide.", param="pillars")
        axis = d / dist
        ts = np.linspace(0.3, 0.7, 41)
        seg = left[None] + ts[:, None] * d[None]
        vals = ndi.map_coordinates(mean, [np.clip(seg[:, 0], 0, Y - 1), np.clip(seg[:, 1], 0, X - 1)], order=1)
        tissue_dark = bool(np.mean(vals < thr) >= 0.5)
    else:
        cy0, cy1, cx0, cx1 = int(0.4 * Y), int(0.6 * Y) + 1, int(0.4 * X), int(0.6 * X) + 1
        tissue_dark = bool(dark[cy0:cy1, cx0:cx1].mean() >= 0.5)
    mask = dark if tissue_dark else ~dark
    r = max(1, int(round(sigma)))
    se = ndi.generate_binary_structure(2, 1)
    mask = ndi.binary_opening(mask, se, iterations=r)
    mask = ndi.binary_closing(mask, se, iterations=r)
    holes = ndi.binary_fill_holes(mask) & ~mask
    hl, hn = ndi.label(holes)
    if hn:
        hs = ndi.sum(holes, hl, index=np.arange(1, hn + 1))
        small = np.flatnonzero(hs < 0.01 * Y * X) + 1
        mask |= np.isin(hl, small)

    if pillars is not None:
        if exclude_pillars_px is not None:
            cut_l = cut_r = float(exclude_pillars_px)
        else:
            img0 = stack.mean(0)
            cap = 0.4 * dist
            cut_l = min(cap, estimate_pillar_radius(img0, left, max_radius_px=cap) + 4.0)
            cut_r = min(cap, estimate_pillar_radius(img0, right, max_radius_px=cap) + 4.0)
        yy, xx = np.mgrid[0:Y, 0:X]
        sax = (yy - left[0]) * axis[0] + (xx - left[1]) * axis[1]
        # cut the mask a little outside the final ends (the smoothing below rounds its corners);
        # the polygon is clipped exactly at the ends afterwards
        over = 2.0 * sigma + 2.0
        mask &= (sax >= max(cut_l - over, 0.0)) & (sax <= dist - max(cut_r - over, 0.0))
    labels, n = ndi.label(mask)
    if n == 0:
        raise InputError("suggest_roi: found no tissue-like region; draw the ROI by hand.", param="roi")
    sizes = ndi.sum(mask, labels, index=np.arange(1, n + 1))
    keep = int(np.argmax(sizes)) + 1
    if pillars is not None:
        ts = np.linspace(0.0, 1.0, 400)
        seg = left[None] + ts[:, None] * (right - left)[None]
        iy = np.clip(seg[:, 0].round().astype(int), 0, Y - 1)
        ix = np.clip(seg[:, 1].round().astype(int), 0, X - 1)
        hit = labels[iy, ix]
        hit = hit[hit > 0]
        if hit.size:
            cand = np.unique(hit)
            keep = int(cand[np.argmax(sizes[cand - 1])])
    else:
        central = labels[cy0:cy1, cx0:cx1]
        central = central[central > 0]
        if central.size:
            keep = int(np.bincount(central).argmax())
    comp = labels == keep
    if comp.mean() > 0.9:
        raise InputError("suggest_roi: could not separate the tissue from the background; draw the ROI by hand.",
                         param="roi")
    comp = ndi.gaussian_filter(comp.astype(np.float32), sigma) > 0.5
    if not comp.any():
        raise InputError("suggest_roi: the tissue region vanished after smoothing; draw the ROI by hand.",
                         param="roi")
    contours, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)
    eps = float(simplify_px) if simplify_px is not None else 1.5
    c = cv2.approxPolyDP(c, eps, True).reshape(-1, 2).astype(float)
    poly = c[:, ::-1]  # (x, y) -> (y, x)
    if pillars is not None:
        # straight ends perpendicular to the axis, so the VP grid's end columns span the width
        poly = clip_half_plane(poly, left + cut_l * axis, axis)
        poly = clip_half_plane(poly, right - cut_r * axis, -axis)
    if poly.shape[0] < 3 or polygon_area(poly) < 16:
        raise InputError("suggest_roi: the suggested region is too small; draw the ROI by hand.", param="roi")
    return poly
