"""Motion of the static background: an independent measurement of stage/camera drift.

The substrate around the tissue does not contract. Whatever rigid motion it shows over the
recording is a drift of the whole field of view (stage, focus, camera); a contracting tissue
cannot produce it. :func:`measure_background_motion` registers *all* background pixels (outside
the ROI and away from the pillars, :func:`background_mask`) of every frame to a template by a
global translation with a brightness gain and offset (Gauss–Newton on a cubic-spline
interpolant). Every pixel counts by its texture: the normal equations weigh each one by its
squared intensity gradient, so a faint, sparse texture still adds up over 10⁴–10⁵ pixels.

Two things keep a faint background unbiased. (1) Noise in the gradients shrinks a
gradient-based shift estimate towards zero (regression dilution), so both images are smoothed
slightly (σ = ``smooth_px``) before registration, removing noise above the texture's band.
(2) The template is rebuilt from the mean of all frames aligned by the first pass (noise ÷ √T)
and the registration repeated (``passes``). docs/closed_loop.md gives the measured errors.

Uncertainty: the background is split into spatial regions (tiles); each region's shift is the
global one plus its own linearised correction. Their scatter measures what a single number
hides — noise and any region-dependent systematic error (tissue halo leaking into the mask,
uneven illumination, non-rigid motion). The drift velocity is reported with a statistical
error (regression of the global shift on time, inflated for correlated residuals) and a
systematic one (the standard error of the regions' velocities), and with a ``reliable`` flag
(at least three regions whose texture pins their shift to ≤ 0.05 px, see
:meth:`BackgroundMotion.velocity_estimate`).

The closed loop uses it to check the ``rigid_drift`` effect: a drift that the fit proposes but
the background does not show is not a drift (see :mod:`napari_eht_vp.core.fit.library`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError
from .frames import n_frames, read_frame
from .registration import (box_work, gaussian_kernel, gaussian_smooth, spline_coefficients,
                           spline_coefficients_in_boxes, spline_sample)

__all__ = ["BackgroundMotion", "background_mask", "measure_background_motion"]

#: a region counts for the uncertainty when its texture pins its shift to this (px, 1 σ per frame)
REGION_MAX_SIGMA_PX = 0.05


@dataclasses.dataclass
class BackgroundMotion:
    """Rigid motion of the background relative to the reference frame.

    shift_px : (T, 2) global (dy, dx) px of the background in every frame.
    points_px : (K, 2) centres (y, x) px of the regions.
    spread_px : (T,) standard error of the global shift from the regions' scatter (px).
    reference_frame : frame the shifts refer to.
    region_shift_px : (T, K, 2) shift of every region (px).
    region_sigma_px : (K,) texture-limited 1-σ precision of a region's shift per frame (px).
    n_pixels : background pixels used; noise_level : residual intensity noise (image units).
    """

    shift_px: np.ndarray
    points_px: np.ndarray
    spread_px: np.ndarray
    reference_frame: int
    region_shift_px: np.ndarray | None = None
    region_sigma_px: np.ndarray | None = None
    n_pixels: int = 0
    noise_level: float = float("nan")

    @property
    def valid_regions(self) -> np.ndarray:
        """Bool (K,): regions whose texture pins their shift to ≤ :data:`REGION_MAX_SIGMA_PX`."""
        if self.region_sigma_px is None:
            return np.zeros(0, bool)
        return np.isfinite(self.region_sigma_px) & (self.region_sigma_px <= REGION_MAX_SIGMA_PX)

    def velocity(self, fps: float, pixel_size_um: float) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares drift velocity (vy, vx) µm/s and its 1-σ error (µm/s), statistical and
        systematic combined (:meth:`velocity_estimate`)."""
        est = self.velocity_estimate(fps, pixel_size_um)
        return est["velocity_um_s"], est["sigma_um_s"]

    def velocity_estimate(self, fps: float, pixel_size_um: float) -> dict:
        """Drift velocity with its uncertainty.

        ``velocity_um_s`` (vy, vx): slope of the global shift on time. ``sigma_stat_um_s``: its
        regression standard error, inflated by (1 + ρ)/(1 − ρ) for the lag-1 autocorrelation ρ of
        the residuals. ``sigma_sys_um_s``: standard error of the valid regions' velocities (their
        scatter holds the region-dependent systematic errors). ``sigma_um_s``: both combined.
        ``reliable``: ≥ 3 valid regions.
        """
        T = self.shift_px.shape[0]
        t = np.arange(T) / float(fps)
        tc = t - t.mean()
        stt = max(float(tc @ tc), 1e-12)
        y = self.shift_px * float(pixel_size_um)
        v = (tc @ (y - y.mean(axis=0))) / stt
        resid = y - y.mean(axis=0) - np.outer(tc, v)
        dof = max(T - 2, 1)
        s2 = np.sum(resid**2, axis=0) / dof
        rho = np.zeros(2)
        for i in range(2):
            den = float(resid[:, i] @ resid[:, i])
            if den > 0 and T > 3:
                rho[i] = float(np.clip(resid[1:, i] @ resid[:-1, i] / den, 0.0, 0.95))
        infl = (1 + rho) / (1 - rho)
        s_stat = np.sqrt(s2 * infl / stt)
        ok = self.valid_regions
        s_sys = np.full(2, np.nan)
        v_regions = None
        if self.region_shift_px is not None and ok.sum() >= 2:
            yr = self.region_shift_px[:, ok] * float(pixel_size_um)  # (T, K, 2)
            v_regions = np.einsum("t,tkc->kc", tc, yr - yr.mean(axis=0)) / stt
            s_sys = np.std(v_regions, axis=0, ddof=1) / math.sqrt(ok.sum())
        sigma = np.sqrt(s_stat**2 + np.nan_to_num(s_sys) ** 2)
        return {
            "velocity_um_s": v, "sigma_um_s": sigma, "sigma_stat_um_s": s_stat, "sigma_sys_um_s": s_sys,
            "reliable": bool(ok.sum() >= 3), "n_regions": int(ok.sum()),
            "region_velocity_um_s": None if v_regions is None else v_regions,
        }

    def to_dict(self, fps: float | None = None, pixel_size_um: float | None = None) -> dict:
        d = {
            "method": "global Gauss–Newton registration of all background pixels (texture-weighted), "
                      "template = mean of the aligned frames",
            "n_points": int(self.valid_regions.sum()) if self.region_sigma_px is not None else int(self.points_px.shape[0]),
            "n_regions": int(self.points_px.shape[0]),
            "n_pixels": int(self.n_pixels),
            "points_px": np.round(self.points_px, 2).tolist(),
            "region_sigma_px": None if self.region_sigma_px is None else np.round(self.region_sigma_px, 5).tolist(),
            "reference_frame": int(self.reference_frame),
            "shift_px": np.round(self.shift_px, 5).tolist(),
            "rms_px": float(np.sqrt(np.mean(np.sum(self.shift_px**2, axis=1)))),
            "max_px": float(np.max(np.hypot(self.shift_px[:, 0], self.shift_px[:, 1]))),
            "median_spread_px": float(np.nanmedian(self.spread_px)) if np.isfinite(self.spread_px).any() else None,
            "noise_level": None if not math.isfinite(self.noise_level) else float(self.noise_level),
        }
        if fps and pixel_size_um:
            est = self.velocity_estimate(fps, pixel_size_um)
            d["velocity_um_s"] = [float(x) for x in est["velocity_um_s"]]
            d["velocity_sigma_um_s"] = [float(x) for x in est["sigma_um_s"]]
            d["velocity_sigma_stat_um_s"] = [float(x) for x in est["sigma_stat_um_s"]]
            d["velocity_sigma_sys_um_s"] = [None if not math.isfinite(x) else float(x) for x in est["sigma_sys_um_s"]]
            d["reliable"] = est["reliable"]
        return d


def background_mask(shape_yx, roi=None, pillar_points=None, pillar_radius_px=None,
                    roi_margin_px: float = 25.0, border_px: float = 0.0) -> np.ndarray:
    """Bool (Y, X) mask of pixels that are background: outside the ROI grown by
    ``roi_margin_px`` and outside discs of 2.5 × ``pillar_radius_px`` (tissue wraps around the
    pillars) around the pillar points; ``border_px`` from the image border."""
    from .roi import roi_mask

    Y, X = (int(v) for v in shape_yx)
    keep = np.ones((Y, X), bool)
    if roi is not None:
        inside = roi_mask(roi, (Y, X))
        if inside.any():
            keep &= ndi.distance_transform_edt(~inside) > roi_margin_px
    if pillar_points is not None:
        r = float(pillar_radius_px) if pillar_radius_px else 0.05 * min(Y, X)
        yy, xx = np.mgrid[0:Y, 0:X]
        for p in np.asarray(pillar_points, float).reshape(-1, 2):
            keep &= (yy - p[0]) ** 2 + (xx - p[1]) ** 2 > (2.5 * r) ** 2
    if border_px > 0:
        b = int(np.ceil(border_px))
        keep[:b] = keep[-b:] = False
        keep[:, :b] = keep[:, -b:] = False
    return keep


def _shift_int(img: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``out[p] = img[p + d]`` for an integer shift d (edge values repeated)."""
    dy, dx = int(d[0]), int(d[1])
    if dy == 0 and dx == 0:
        return img
    Y, X = img.shape
    yi = np.clip(np.arange(Y) + dy, 0, Y - 1)
    xi = np.clip(np.arange(X) + dx, 0, X - 1)
    return img[np.ix_(yi, xi)]


#: blocks (px) whose pixels' bounding boxes are the crops that :class:`_Registration` filters
_BLOCK_PX = 64
#: how far (px) the shift may move within a frame from the crops' integer placement
_ALLOW_PX = 3
#: pad (px) beyond the Gaussian's radius over which a crop edge's spline error decays (0.268ᵏ)
_SPLINE_PAD_PX = 20


def _pixel_boxes(pix: np.ndarray, block_px: int = _BLOCK_PX) -> np.ndarray:
    """(K, 4) (y0, y1, x0, x1) bounding boxes of the pixels of runs of neighbouring
    ``block_px`` blocks along x (one crop per run: fewer, wider crops than one per block)."""
    q = pix.astype(np.int64)
    by, bx = q[:, 0] // block_px, q[:, 1] // block_px
    out = []
    for row in np.unique(by):
        in_row = by == row
        cols = np.unique(bx[in_row])
        runs = np.split(cols, np.flatnonzero(np.diff(cols) > 1) + 1)
        for run in runs:
            sel = q[in_row & (bx >= run[0]) & (bx <= run[-1])]
            lo, hi = sel.min(axis=0), sel.max(axis=0) + 1
            out.append((lo[0], hi[0], lo[1], hi[1]))
    return np.asarray(out, np.int64).reshape(-1, 4)


class _Registration:
    """Translation + gain + offset registration of a set of pixels to a template.

    The frame's smoothing and spline prefilter run only on crops around the pixels' blocks
    (:func:`~.registration.spline_coefficients_in_boxes`: the full frame's coefficients there to
    < 1e-11 relative), placed at the integer part of the starting shift; should the shift move
    more than :data:`_ALLOW_PX` from it within the frame, the frame is filtered whole."""

    def __init__(self, template: np.ndarray, pix: np.ndarray, labels: np.ndarray, n_regions: int, smooth_px: float):
        self.pix = pix  # (n, 2) float pixel coordinates (y, x)
        self.labels = labels
        self.K = n_regions
        self.smooth = float(smooth_px)
        tmpl = gaussian_smooth(template, self.smooth) if self.smooth > 0 else template
        gy, gx = np.gradient(tmpl)
        yy, xx = pix[:, 0].astype(int), pix[:, 1].astype(int)
        self.T = tmpl[yy, xx]
        self.G = np.column_stack([gy[yy, xx], gx[yy, xx]])
        self.A = np.column_stack([self.G, self.T, np.ones(self.T.size)])
        self.AtA = self.A.T @ self.A + 1e-12 * np.eye(4)
        # per region: the least-squares solution operator of its linearised correction
        self.region_sel, self.region_pinv = [], []
        for k in range(self.K):
            sel = np.flatnonzero(self.labels == k)
            self.region_sel.append(sel)
            self.region_pinv.append(np.linalg.pinv(self.A[sel]) if sel.size >= 20 else None)
        self.shape = template.shape
        self.boxes = _pixel_boxes(pix)
        self.pad = (gaussian_kernel(self.smooth).size - 1) // 2 + _SPLINE_PAD_PX
        self._coef = np.zeros(self.shape, np.float64)
        self._work = None  # scratch of the crops' filter, kept between frames

    def _prepare(self, img):
        s = gaussian_smooth(img, self.smooth) if self.smooth > 0 else img  # = ndi.gaussian_filter
        return spline_coefficients(s)  # = ndi.spline_filter(order=3, mirror), compiled

    def _prepare_boxes(self, img, shift):
        """Coefficients valid for samples within :data:`_ALLOW_PX` of ``pix + shift``."""
        Y, X = self.shape
        b = self.boxes + np.repeat(np.asarray(shift, np.int64), 2)[None, :]
        g = _ALLOW_PX + 3  # the cubic's taps reach floor(q) − 1 … floor(q) + 2
        lim = np.array([Y, Y, X, X])
        inner = np.clip(b + np.array([-g, g, -g, g]), 0, lim)
        outer = np.clip(inner + np.array([-self.pad, self.pad, -self.pad, self.pad]), 0, lim)
        self._work = box_work(outer, self._work)
        return spline_coefficients_in_boxes(img, outer, inner, self.smooth, out=self._coef, work=self._work)

    def register(self, img, d0, max_iter: int = 10, tol_px: float = 1e-4):
        """(d (2,), gain, offset, warped values (n,)) for frame ``img`` from start ``d0``."""
        d = np.asarray(d0, float).copy()
        if not np.all(np.isfinite(d)):
            return None
        placed = np.round(d).astype(np.int64)
        coef = self._prepare_boxes(img, placed)
        whole = False
        g, c = 1.0, 0.0
        A, AtA = self.A, self.AtA
        vals = np.empty(self.pix.shape[0])
        for _ in range(max_iter):
            if not whole and np.max(np.abs(d - placed)) > _ALLOW_PX:
                coef, whole = self._prepare(img), True
            spline_sample(coef, self.pix + d, out=vals)
            e = vals - (g * self.T + c)
            # vals(d + Δ) ≈ vals + G Δ (template gradient); model g T + c
            step = np.linalg.solve(AtA, A.T @ (-e))
            d += step[:2]
            g -= step[2]
            c -= step[3]
            if not np.all(np.isfinite(d)):
                return None
            if np.hypot(*step[:2]) < tol_px:
                break
        if not whole and np.max(np.abs(d - placed)) > _ALLOW_PX:
            coef = self._prepare(img)
        vals = spline_sample(coef, self.pix + d)
        return d, g, c, vals

    def regions(self, vals, d, g, c):
        """Per-region shifts (K, 2) (the global one plus each region's linearised correction) and the
        residual noise."""
        e = vals - (g * self.T + c)
        out = np.full((self.K, 2), np.nan)
        for k in range(self.K):
            P = self.region_pinv[k]
            if P is None:
                continue
            step = P @ (-e[self.region_sel[k]])
            if np.all(np.isfinite(step)):
                out[k] = d + step[:2]
        return out, float(np.std(e))


def measure_background_motion(frames, reference: int, mask: np.ndarray, radius_px: float = 20.0,
                              max_points: int | None = None, *, smooth_px: float = 1.0,
                              max_pixels: int = 20000, regions: tuple[int, int] = (3, 4),
                              passes: int = 2) -> BackgroundMotion | None:
    """Global rigid shift (px) of the background in every frame (see the module docstring).

    ``frames``: (T, Y, X) array-like read frame by frame; ``mask``: bool (Y, X), True on
    background (:func:`background_mask`). Pixels within ``radius_px`` / 4 of the mask edge are
    left out (interpolation reaches across it); at most ``max_pixels`` are used (the most
    textured of each region). ``regions``: (rows, cols) tiles of the mask's bounding box.
    ``passes``: registrations, each against the mean of the frames aligned by the previous one.
    ``max_points`` is accepted for compatibility and ignored. Returns None when the mask holds
    too little background (fewer than 200 usable pixels).
    """
    del max_points
    T = n_frames(frames)
    ref = read_frame(frames, reference, dtype=np.float64)
    Y, X = ref.shape[:2]
    mask = np.asarray(mask, bool)
    if mask.shape != (Y, X):
        raise InputError(f"Background mask has shape {mask.shape}, expected the frame shape {(Y, X)}.")
    margin = max(2.0, float(radius_px) / 4.0)
    inner = ndi.distance_transform_edt(np.pad(mask, 1, constant_values=False))[1:-1, 1:-1] > margin
    if inner.sum() < 200:
        return None
    ys, xs = np.nonzero(inner)
    ry, rx = (max(1, int(v)) for v in regions)
    by = np.clip(((ys - ys.min()) * ry) // max(ys.max() - ys.min() + 1, 1), 0, ry - 1)
    bx = np.clip(((xs - xs.min()) * rx) // max(xs.max() - xs.min() + 1, 1), 0, rx - 1)
    labels = (by * rx + bx).astype(int)
    sm = ndi.gaussian_filter(ref, smooth_px) if smooth_px > 0 else ref
    gy, gx = np.gradient(sm)
    energy = (gy**2 + gx**2)[ys, xs]
    K = ry * rx
    keep = np.zeros(ys.size, bool)
    per = max(int(max_pixels) // K, 50)
    for k in range(K):
        idx = np.flatnonzero(labels == k)
        if idx.size > per:
            idx = idx[np.argsort(-energy[idx])[:per]]
        keep[idx] = True
    ys, xs, labels = ys[keep], xs[keep], labels[keep]
    # renumber the non-empty regions
    used = np.unique(labels)
    labels = np.searchsorted(used, labels)
    K = used.size
    pix = np.column_stack([ys, xs]).astype(float)
    centres = np.array([pix[labels == k].mean(axis=0) for k in range(K)])

    order = list(range(reference + 1, T)) + list(range(reference - 1, -1, -1))
    template = ref
    shifts = np.zeros((T, 2))
    region = np.full((T, K, 2), np.nan)
    noise = float("nan")
    n_pass = max(1, int(passes))
    for k_pass in range(n_pass):
        reg = _Registration(template, pix, labels, K, smooth_px)
        acc = np.zeros_like(ref) if k_pass < n_pass - 1 else None
        new_shift = np.zeros((T, 2))
        noises = []
        prev = np.zeros(2)
        for t in [reference] + order:
            if t == reference - 1:  # the backward pass starts again at the reference
                prev = new_shift[reference].copy()
            img = read_frame(frames, t, dtype=np.float64)
            res = reg.register(img, prev)
            if res is None:
                new_shift[t] = prev
                continue
            d, g, c, vals = res
            new_shift[t] = d
            region[t], nz = reg.regions(vals, d, g, c)
            noises.append(nz)
            prev = d
            if acc is not None:  # align to the nearest pixel (cheap; the template's blur is symmetric)
                acc += (_shift_int(img, np.round(d).astype(int)) - c) / (g if abs(g) > 1e-6 else 1.0)
        shifts = new_shift
        noise = float(np.median(noises)) if noises else float("nan")
        if acc is not None:
            template = acc / T
    # texture-limited precision of every region: σ_d ≈ σ_noise / √(Σ|∇|²/2) per component
    reg_final = _Registration(template, pix, labels, K, smooth_px)
    g2 = np.array([np.sum(reg_final.G[labels == k] ** 2) / 2.0 for k in range(K)])
    region_sigma = np.where(g2 > 0, noise / np.sqrt(np.maximum(g2, 1e-300)), np.inf)
    rel = shifts - shifts[reference]
    region_rel = region - region[reference][None]
    ok = np.isfinite(region_sigma) & (region_sigma <= REGION_MAX_SIGMA_PX)
    spread = np.full(T, np.nan)
    if ok.sum() >= 2:
        spread = np.hypot(*np.nanstd(region_rel[:, ok], axis=1, ddof=1).T) / math.sqrt(ok.sum())
    return BackgroundMotion(shift_px=rel, points_px=centres, spread_px=spread, reference_frame=int(reference),
                            region_shift_px=region_rel, region_sigma_px=region_sigma, n_pixels=int(pix.shape[0]),
                            noise_level=noise)
