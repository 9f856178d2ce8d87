"""Pillar tops as circles: the top found from a click, and both tops found automatically.

A pillar top seen from above is a disc whose edge is a sharp intensity step (bright top /
dark tissue wrap on brightfield EHT recordings, or the reverse). :func:`fit_pillar_top`
finds it from any point on the top:

1. *consensus edge*: from the current centre, 120 rays (image smoothed with σ = 1.5 px); on
   each, every local maximum of the radial step of the polarity the rays share (at least 0.3
   of the ray's strongest) is a candidate. The circle is the one through three candidates that
   the most rays have a candidate on (within 4 % of its radius); each ray then contributes its
   candidate nearest that circle (none where the outline is hidden), and a geometric
   Gauss–Newton fit with Tukey weights refines it; repeated from the new centre until it moves
   < 0.05 px. Tissue lying over (or beside) part of the rim gives those rays two steps
   (top → band, band → ring); which one is the outline is decided by the rest of the circle,
   not by each step's strength, and the sector does not pull the fit as it pulls a
   least-squares start. A found top needs at least 35 % of the rays' *strongest* step on its
   circle (pure noise: 12–13 %) and half the rays on it in all.
2. *half-level edge*: from that circle, each ray's crossing of the level halfway between the
   top's inside (median within 0.6 R) and the darkest ring outside it, on the rays whose
   outline is a single clean step (no second step of ≥ 0.15 of the strongest near the rim);
   the circle is fitted again to these crossings. The half level follows the outline of a top
   whose brightness falls off gradually towards the rim (the real movie), where the steepest
   step lies further out.

Accuracy on synthetic tops with a band over or beside the rim, click independence and the
comparison with the real movie's label mask are measured in docs/reliability.md (§5) and
tested in tests/reliability/test_pillar_force.py.

:func:`detect_pillar_tops` finds both tops without clicks: circle candidates from OpenCV's
gradient Hough transform (``cv2.HOUGH_GRADIENT_ALT``), each refined with
:func:`fit_pillar_top` and scored by its edge contrast; the pair is the best-scoring one of
similar radii at the two ends of the tissue axis (of the ROI when given).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError

__all__ = ["PillarTop", "fit_pillar_top", "detect_pillar_tops"]

#: smoothing (Gaussian σ, px) of the image the edges are found on
EDGE_SIGMA_PX = 1.5
_N_RAYS = 120
#: an edge whose points scatter by more than this fraction of its radius is not a pillar top
#: (the real example movie's tops: 0.035–0.044; pure noise: ~0.2)
MAX_EDGE_RMS_FRACTION = 0.1
#: a local maximum of the radial step at least this fraction of its ray's strongest is an edge candidate
CANDIDATE_FRACTION = 0.3
#: a ray with a second step of at least this fraction of its strongest near the rim (tissue over the
#: rim) is left out of the final refinement of the outline
SECOND_STEP_FRACTION = 0.15
#: edge points within this fraction of the radius (at least 1 px) of a candidate circle agree with it
CONSENSUS_TOL = 0.04
#: at least this fraction of the rays must have their strongest step on the top's outline
MIN_STRONG_FRACTION = 0.35


@dataclasses.dataclass
class PillarTop:
    """A pillar top found in an image.

    center_yx : centre (px). edge_radius_px : radius of the top's edge (px).
    rms_px : RMS distance of the edge points from the circle (px). inliers : fraction of
    rays whose edge point agrees with the circle. contrast : mean edge step (image units per
    px). click_yx : the point it was found from (None when detected).
    """

    center_yx: np.ndarray
    edge_radius_px: float
    rms_px: float
    inliers: float
    contrast: float = 0.0
    click_yx: np.ndarray | None = None

    def to_dict(self) -> dict:
        return {"center_yx": [float(v) for v in self.center_yx], "edge_radius_px": float(self.edge_radius_px),
                "rms_px": float(self.rms_px), "inliers": float(self.inliers),
                "click_yx": None if self.click_yx is None else [float(v) for v in self.click_yx]}


def _rays(img, c, r):
    """Profiles (n_rays, len(r)) of ``img`` along rays from ``c`` and the in-image mask."""
    Y, X = img.shape
    ang = np.linspace(0, 2 * np.pi, _N_RAYS, endpoint=False)
    yy = c[0] + r[None, :] * np.sin(ang)[:, None]
    xx = c[1] + r[None, :] * np.cos(ang)[:, None]
    inside = (yy >= 0) & (yy <= Y - 1) & (xx >= 0) & (xx <= X - 1)
    prof = ndi.map_coordinates(img, [np.clip(yy, 0, Y - 1), np.clip(xx, 0, X - 1)], order=1)
    return prof, inside, ang


def _step_candidates(img, c, rmin, rmax, fraction=None):
    """Candidate edge points on rays from ``c``: every local maximum of the radial step of the
    polarity the rays share that is at least ``CANDIDATE_FRACTION`` of its ray's strongest one
    (sub-pixel: parabola through the gradient samples). Returns (pts (M, 2), ray (M,),
    strength (M,), polarity)."""
    r = np.arange(rmin, rmax, 0.5)
    prof, inside, ang = _rays(img, c, r)
    g = np.gradient(prof, r, axis=1)
    g[~inside] = 0.0
    s = 1.0 if np.median(g.max(axis=1)) > np.median(-g.min(axis=1)) else -1.0
    a = s * g
    mid = a[:, 1:-1]
    peak = (mid > a[:, :-2]) & (mid >= a[:, 2:]) & (mid > 0)
    peak &= mid >= (CANDIDATE_FRACTION if fraction is None else fraction) * a.max(axis=1, keepdims=True)
    k, i = np.nonzero(peak)
    i = i + 1
    lo, hi, am = a[k, i - 1], a[k, i + 1], a[k, i]
    d = lo - 2 * am + hi
    rr = r[i] + np.where(d < 0, 0.25 * (lo - hi) / np.where(d < 0, d, -1.0), 0.0)  # 0.5 px samples
    pts = np.column_stack([c[0] + rr * np.sin(ang[k]), c[1] + rr * np.cos(ang[k])])
    return pts.reshape(-1, 2), k, am, s


def _circumcircles(a, b, c):
    """Centres (K, 2) and radii (K,) of the circles through point triples (K, 2) each; None
    rows (NaN) where the points are (nearly) collinear."""
    m = np.stack([b - a, c - a], axis=1) * 2.0                     # (K, 2, 2)
    rhs = np.stack([(b * b).sum(1) - (a * a).sum(1), (c * c).sum(1) - (a * a).sum(1)], axis=1)
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    scale = np.maximum(1.0, np.abs(m).max(axis=(1, 2))) ** 2
    det = np.where(np.abs(det) > 1e-6 * scale, det, np.nan)
    oy = (rhs[:, 0] * m[:, 1, 1] - m[:, 0, 1] * rhs[:, 1]) / det
    ox = (m[:, 0, 0] * rhs[:, 1] - rhs[:, 0] * m[:, 1, 0]) / det
    o = np.column_stack([oy, ox])
    return o, np.hypot(*(a - o).T)


def _consensus_edge(pts, ray, strength, n_rays, origin, rmin, rmax, n_trials: int = 600):
    """Edge points chosen by consensus around the circle.

    The circle through three candidate steps (of different rays) that the most rays have a
    candidate on (within ``CONSENSUS_TOL`` × its radius, at least 1 px); only circles of radius
    ``rmin``…``rmax`` holding the rays' ``origin`` (a ray from inside meets the outline once).
    Then on every ray the candidate nearest that circle, when within twice the tolerance.
    Where tissue lies over part of the rim, those rays have two steps (top → band, band →
    ring); which one is the top's outline is decided by the circle the other arcs agree on,
    not by the strength of each step, and the sector does not pull the circle as it pulls a
    least-squares fit. Rays whose outline is hidden give no point.

    Deterministic (fixed seed). Returns (points (n, 2), ray ids (n,), candidate indices (n,),
    strong: the fraction of all rays whose strongest step is on the circle) or None."""
    rays = np.unique(ray)
    if len(rays) < 8:
        return None
    idx = np.random.default_rng(0).integers(0, len(pts), (n_trials, 3))
    r3 = ray[idx]
    idx = idx[(r3[:, 0] != r3[:, 1]) & (r3[:, 0] != r3[:, 2]) & (r3[:, 1] != r3[:, 2])]
    o, R = _circumcircles(pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]])
    ok = np.isfinite(R) & (R >= rmin) & (R <= rmax)
    ok[ok] &= np.hypot(*(o[ok] - origin).T) < R[ok]
    o, R = o[ok], R[ok]
    if len(R) == 0:
        return None
    res = np.abs(np.hypot(pts[None, :, 0] - o[:, 0, None], pts[None, :, 1] - o[:, 1, None]) - R[:, None])
    best = np.stack([res[:, ray == k].min(axis=1) for k in rays], axis=1)  # (K, rays): nearest candidate
    tol = np.maximum(1.0, CONSENSUS_TOL * R)[:, None]
    inl = best < tol
    count = inl.sum(1)
    spread = np.where(inl, best, 0.0).sum(1) / np.maximum(count, 1)  # tie-break: the tighter consensus
    j = int(np.lexsort((spread, -count))[0])
    chosen, n_strong = [], 0
    for n, k in enumerate(rays):
        sel = np.flatnonzero(ray == k)
        m = sel[np.argmin(res[j, sel])]
        if res[j, m] < 2.0 * tol[j, 0]:
            chosen.append(m)
        n_strong += bool(res[j, sel[np.argmax(strength[sel])]] < tol[j, 0])
    chosen = np.asarray(chosen, int)
    return pts[chosen].reshape(-1, 2), ray[chosen], chosen, n_strong / n_rays


def _half_level_points(img, c, R, polarity):
    """Edge points where each ray crosses the level halfway between the top and the ring
    outside it; (pts, contrast, ray ids)."""
    r = np.arange(0.3 * R, 1.4 * R, 0.25)
    prof, inside, ang = _rays(img, c, r)
    # polarity-corrected profiles fall from the top outwards (polarity: sign of the edge step)
    p = -polarity * np.where(inside, prof, np.nan)
    with np.errstate(all="ignore"):
        top = np.nanmedian(p[:, r < 0.6 * R])
        lows = np.nanmin(np.where(r[None] > R, p, np.nan), axis=1)
        outer = np.nanmedian(lows)
    if not np.isfinite(top) or not np.isfinite(outer) or top <= outer:
        return np.zeros((0, 2)), 0.0, np.zeros(0, int)
    thr = outer + 0.5 * (top - outer)
    pts, ids = [], []
    for k in range(_N_RAYS):
        row = p[k]
        cross = np.flatnonzero((row[:-1] >= thr) & (row[1:] < thr) & (r[:-1] > 0.5 * R))
        if cross.size == 0 or not inside[k, cross[0] + 1]:
            continue
        i = cross[0]
        f = (row[i] - thr) / (row[i] - row[i + 1])
        rr = r[i] + f * (r[1] - r[0])
        pts.append([c[0] + rr * np.sin(ang[k]), c[1] + rr * np.cos(ang[k])])
        ids.append(k)
    return np.asarray(pts, float).reshape(-1, 2), float(top - outer) / max(R, 1.0), np.asarray(ids, int)


def _fit_circle(p, w=None, start=None):
    """Robust circle (centre (2,), radius, rms of inliers, inlier fraction) through points (M, 2)."""
    if p.shape[0] < 8:
        return None
    if start is not None:
        c, R = np.asarray(start[0], float), float(start[1])
    else:
        y, x = p[:, 0], p[:, 1]
        w = np.ones(len(p)) if w is None else np.asarray(w, float)
        A = np.column_stack([x, y, np.ones_like(x)])
        sol, *_ = np.linalg.lstsq(A * w[:, None], (x * x + y * y) * w, rcond=None)
        c = np.array([sol[1] / 2, sol[0] / 2])
        R = float(np.sqrt(max(sol[2] + c @ c, 1e-12)))
    res = np.zeros(len(p))
    s = 1.0
    for _ in range(30):
        d = p - c
        dist = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
        res = dist - R
        s = 1.4826 * float(np.median(np.abs(res))) + 1e-3
        u = res / (4.685 * s)
        wt = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        J = np.column_stack([-d[:, 0] / dist, -d[:, 1] / dist, -np.ones_like(dist)])
        H = J.T @ (J * wt[:, None]) + 1e-9 * np.eye(3)
        step = np.linalg.solve(H, J.T @ (wt * res))
        c = c - step[:2]
        R = R - float(step[2])
        if np.abs(step).max() < 1e-4:
            break
    inl = np.abs(res) < 3 * s
    rms = float(np.sqrt(np.mean(res[inl] ** 2))) if inl.any() else float("inf")
    return c, float(R), rms, float(inl.mean())


def _edge_fit(img, c, rmin, rmax):
    """(circle fit, contrast, strong) from the consensus edge points of rays from ``c``; fit None
    when no circle is found. contrast: median step strength of the chosen points (image
    units/px); strong: fraction of all rays whose strongest step is on the consensus circle
    (a top's outline is the dominant step on most rays; on noise it is not)."""
    pts, ray, strength, polarity = _step_candidates(img, c, rmin, rmax)
    chosen = _consensus_edge(pts, ray, strength, _N_RAYS, np.asarray(c, float), rmin, rmax)
    if chosen is None:
        return None, 0.0, 0.0, polarity, None
    sel_pts, sel_ray, sel_idx, strong = chosen
    fit = _fit_circle(sel_pts)
    if fit is None:
        return None, 0.0, 0.0, polarity, None
    st = strength[sel_idx]
    c_, R_, rms_, inl_ = fit
    # rays whose outline is one clean step: no other step (of even SECOND_STEP_FRACTION of the
    # ray's strongest) between half the radius and the outline, nor just outside it
    weak, wray, _, _ = _step_candidates(img, c, rmin, rmax, fraction=SECOND_STEP_FRACTION)
    rw = np.hypot(*(weak - c_).T)
    near_rim = (rw > 0.5 * R_) & (rw < R_ + 3.0 * EDGE_SIGMA_PX + 2.0)
    counts = np.bincount(wray[near_rim], minlength=_N_RAYS)
    single = np.zeros(_N_RAYS, bool)
    single[sel_ray] = counts[sel_ray] == 1
    # inlier fraction over all rays (a ray without an agreeing point counts against the circle)
    return (c_, R_, rms_, inl_ * len(sel_pts) / _N_RAYS), float(np.median(st)), strong, polarity, single


def fit_pillar_top(image, click_yx, *, max_radius_px: float = 80.0, min_radius_px: float = 4.0,
                   max_iter: int = 8) -> PillarTop:
    """The pillar top (circle) holding ``click_yx`` (see the module docstring).

    Raises :class:`InputError` when no circular edge is found around the click (the point is
    not on a pillar top, or the top is larger than ``max_radius_px``).
    """
    img = ndi.gaussian_filter(np.asarray(image, np.float64), EDGE_SIGMA_PX)
    click = np.asarray(click_yx, float).reshape(2)
    c = click.copy()
    fit = single = None
    contrast = strong = 0.0
    for it in range(max_iter):
        rmax = max_radius_px if fit is None else min(max_radius_px, 1.5 * fit[1] + 4.0)
        new, con, st, pol, sgl = _edge_fit(img, c, min_radius_px if it == 0 else 2.0, rmax)
        if new is None or not (min_radius_px <= new[1] <= max_radius_px):
            break
        fit, contrast, strong, polarity, single = new, con, st, pol, sgl
        moved = float(np.hypot(*(fit[0] - c)))
        c = fit[0]
        if moved < 0.05:
            break
    if fit is None or fit[3] < 0.5 or strong < MIN_STRONG_FRACTION:
        raise InputError(f"No pillar-top edge found around the point [y={click[0]:.1f}, x={click[1]:.1f}] px: place "
                         f"it on a pillar top (radius {min_radius_px:g}–{max_radius_px:g} px), or give the disc "
                         "radius (radius_px / a pillar mask).", param="pillars")
    c, R, rms, inl = fit
    # refine on the half-level crossings of the rays where the outline is one clean step (rays with
    # a second step — something lying over the rim — only took part in the consensus above)
    use = single if single is not None and single.sum() >= 0.5 * _N_RAYS else np.ones(_N_RAYS, bool)
    for _ in range(3):
        pts, _, ids = _half_level_points(img, c, R, polarity)
        keep = use[ids]
        f2 = _fit_circle(pts[keep], start=(c, R))
        if f2 is None or not (min_radius_px <= f2[1] <= max_radius_px) or f2[3] * keep.sum() < 0.5 * use.sum():
            break
        moved = float(np.hypot(*(f2[0] - c)))
        c, R, rms, inl = f2[0], f2[1], f2[2], f2[3] * keep.sum() / use.sum()
        if moved < 0.05:
            break
    if rms > MAX_EDGE_RMS_FRACTION * R:
        raise InputError(f"No clear circular pillar-top edge around the point [y={click[0]:.1f}, x={click[1]:.1f}] "
                         f"px (edge points scatter by {rms:.1f} px around a {R:.1f} px circle); place it on a pillar "
                         "top, or give the disc radius (radius_px / a pillar mask).", param="pillars")
    if float(np.hypot(*(c - click))) > R:
        raise InputError(f"The point [y={click[0]:.1f}, x={click[1]:.1f}] px is not on the pillar top found next to "
                         f"it (centre [y={c[0]:.1f}, x={c[1]:.1f}], radius {R:.1f} px); place it on the top.",
                         param="pillars")
    return PillarTop(center_yx=np.asarray(c, float), edge_radius_px=float(R), rms_px=float(rms), inliers=float(inl),
                     contrast=abs(float(contrast)), click_yx=click)


def _hough_candidates(img, min_r, max_r, n_max=12) -> np.ndarray:
    """(K, 3) [y, x, r] circle candidates (OpenCV gradient Hough transform)."""
    import cv2

    lo, hi = np.percentile(img, [0.5, 99.5])
    u8 = np.clip(255.0 * (img - lo) / max(hi - lo, 1e-12), 0, 255).astype(np.uint8)
    found = []
    for thr in (0.6, 0.4, 0.2):
        c = cv2.HoughCircles(u8, cv2.HOUGH_GRADIENT_ALT, dp=1.5, minDist=max(2.0, min_r), param1=100, param2=thr,
                             minRadius=int(min_r), maxRadius=int(max_r))
        if c is not None:
            found = [[float(v[1]), float(v[0]), float(v[2])] for v in c[0][:n_max]]
        if len(found) >= 2:
            break
    return np.asarray(found, float).reshape(-1, 3)


def detect_pillar_tops(image, *, roi=None, min_radius_px: float = 8.0, max_radius_px: float | None = None
                       ) -> tuple[PillarTop, PillarTop]:
    """Both pillar tops (left, right) of one frame, without clicks (see the module docstring).

    ``roi``: the tissue polygon [[y, x], ...] px when known: the tops are then sought near its
    two ends along its long axis. ``max_radius_px`` default: a fifth of the smaller image side.
    Left/right follow the image x (then y) order. Raises :class:`InputError` when two tops
    cannot be found.
    """
    img = ndi.gaussian_filter(np.asarray(image, np.float64), EDGE_SIGMA_PX)
    Y, X = img.shape
    rmax = float(max_radius_px if max_radius_px is not None else min(Y, X) / 5.0)
    cands = _hough_candidates(img, min_radius_px, rmax)
    tops: list[PillarTop] = []
    for y, x, r in cands:
        try:
            top = fit_pillar_top(image, (y, x), max_radius_px=min(1.5 * r + 4, rmax * 1.2), min_radius_px=min_radius_px)
        except InputError:
            continue
        if any(np.hypot(*(t.center_yx - top.center_yx)) < 0.5 * t.edge_radius_px for t in tops):
            continue  # the same top twice
        tops.append(top)
    if len(tops) < 2:
        raise InputError(f"Automatic pillar detection found {len(tops)} pillar top(s), not two; place a point on each "
                         "pillar top instead.", param="pillars")
    axis = centre = ends = None
    if roi is not None:
        p = np.asarray(roi, float).reshape(-1, 2)
        centre = p.mean(0)
        w, v = np.linalg.eigh((p - centre).T @ (p - centre))
        axis = v[:, int(np.argmax(w))]
        s = (p - centre) @ axis
        ends = (centre + s.min() * axis, centre + s.max() * axis)
    best, best_score = None, -np.inf
    for i in range(len(tops)):
        for j in range(i + 1, len(tops)):
            a, b = tops[i], tops[j]
            ra, rb = a.edge_radius_px, b.edge_radius_px
            sep = float(np.hypot(*(a.center_yx - b.center_yx)))
            if max(ra, rb) / min(ra, rb) > 1.5 or sep < 2.5 * max(ra, rb):
                continue
            score = (a.contrast * a.inliers / (1 + a.rms_px) + b.contrast * b.inliers / (1 + b.rms_px))
            if ends is not None:
                # each top near one end of the tissue axis (either assignment)
                d1 = np.hypot(*(a.center_yx - ends[0])) + np.hypot(*(b.center_yx - ends[1]))
                d2 = np.hypot(*(a.center_yx - ends[1])) + np.hypot(*(b.center_yx - ends[0]))
                score = score / (1.0 + min(d1, d2) / (ra + rb))
            if score > best_score:
                best, best_score = (a, b), score
    if best is None:
        raise InputError("Automatic pillar detection found no pair of similar circles far enough apart to be the two "
                         "pillar tops; place a point on each pillar top instead.", param="pillars")
    a, b = sorted(best, key=lambda t: (t.center_yx[1], t.center_yx[0]))
    return a, b
