"""Advect virtual particles (and any other points) through optical flow → :class:`Tracks`.

Two modes (``FlowParams.mode``):

* ``"reference"`` (default): the flow u_t is computed from the reference (rest) frame r to
  every frame t, and a particle with rest position x0 is at ``x_t = x0 + u_t(x0)``
  (bicubic sampling of the flow at the sub-pixel point). No drift accumulates, and a
  particle returns exactly to x0 when the tissue returns to rest.
* ``"frame_to_frame"``: u_t is the flow t−1 → t and particles are advected in a
  Lagrangian way, ``x_t = x_{t−1} + u_t(x_{t−1})`` forwards from the reference frame; for
  frames before it the implicit step ``x_{t−1} + u_t(x_{t−1}) = x_t`` is solved by
  fixed-point iteration. Errors accumulate (random walk), but large motions are followed.

The flow is computed on the bounding box of the points (or the given ``bbox``: the ROI
bounding box + ``FlowParams.roi_margin_px``) only.

Quality score
-------------
For every particle and frame the *photometric residual* of its neighbourhood is measured:
the reference frame in a disc of radius ``quality_radius_px`` (5 px) around x0 is compared with
frame t sampled at the tracked positions of the same pixels (``p + u_t(p)`` in reference
mode, i.e. with the local deformation; rigidly shifted by the particle's displacement in
frame-to-frame mode). The residual is the standard deviation of the difference (so a uniform
brightness change does not count) divided by the standard deviation of the reference patch
(its contrast)::

    ρ_t = std(I_t(p + u_t(p)) − I_ref(p)) / std(I_ref(p)),   p in the disc,

and ``quality = 1 / (1 + (ρ90 / 0.5)²)`` with ρ90 the 90th percentile of ρ_t over frames
(1 = perfect; a patch without texture, or one whose match is lost, scores near 0).
Particles with quality < :data:`DOUBTFUL_QUALITY` (0.5) are *doubtful*; particles that leave
the flow domain get quality 0.

Re-tracking without recomputing the flow
----------------------------------------
Pass a :class:`FlowCache` to :func:`track_particles` to keep every frame's flow (bbox only),
then :func:`retrack` moves/added particles in milliseconds. Memory cost: ``T × h × w × 2 ×
4`` bytes for a bbox of h × w px over T frames (e.g. 100 frames of 200 × 500 px = 80 MB),
kept in a temporary ``.npy`` memory map on disk by default (``in_memory=True`` keeps it in RAM).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError
from .roi import roi_bbox
from .tracks import Tracks

__all__ = [
    "DOUBTFUL_QUALITY", "FlowCache", "PointTracks", "track_points", "track_particles", "retrack",
    "resolve_reference",
]

#: particles with a quality score below this are flagged as doubtful
DOUBTFUL_QUALITY = 0.5
_RHO0 = 0.5


def _n_frames(frames) -> int:
    return int(frames.shape[0]) if hasattr(frames, "shape") else len(frames)


def _frame_shape(frames) -> tuple[int, int]:
    if hasattr(frames, "shape") and len(frames.shape) == 3:
        return int(frames.shape[1]), int(frames.shape[2])
    return tuple(np.asarray(frames[0]).shape[:2])


def _crop(frames, t: int, bbox) -> np.ndarray:
    y0, y1, x0, x1 = bbox
    f = frames[int(t)]
    return np.asarray(f[y0:y1, x0:x1] if hasattr(f, "__getitem__") else f, dtype=np.float32)


class FlowCache:
    """Per-frame flow fields of one tracking run (bbox only), for :func:`retrack`.

    Parameters
    ----------
    directory : folder for the temporary ``.npy`` memory map (default: the system temp dir).
    in_memory : keep the flows in a RAM array instead of on disk.

    Memory/disk cost: ``n_frames × h × w × 2 × 4`` bytes (float32 dy, dx) for a flow bbox of
    h × w px. Call :meth:`close` (or use it as a context manager) to delete the file.
    """

    def __init__(self, directory=None, in_memory: bool = False):
        self.directory = directory
        self.in_memory = bool(in_memory)
        self._data: np.ndarray | None = None
        self._tmpdir: str | None = None
        self._have: np.ndarray | None = None
        self.bbox: tuple[int, int, int, int] | None = None
        self.mode: str | None = None
        self.reference: int | None = None
        self.flow_params: dict | None = None
        #: set by track_points when the affine refinement is on: the frames (a reference, not a
        #: copy), the refinement mask and radius, so that :func:`retrack` refines the same way
        self.frames = None
        self.mask = None
        self.refine_radius_px: float | None = None

    # -- lifecycle ---------------------------------------------------------------------
    def allocate(self, n_frames: int, bbox, mode: str, reference: int, flow_params: dict | None = None):
        """Reserve space for ``n_frames`` flows on ``bbox`` = (y0, y1, x0, x1) px."""
        self.close()
        y0, y1, x0, x1 = (int(v) for v in bbox)
        shape = (int(n_frames), y1 - y0, x1 - x0, 2)
        if self.in_memory:
            self._data = np.zeros(shape, np.float32)
        else:
            self._tmpdir = tempfile.mkdtemp(prefix="eht-vp-flowcache-", dir=self.directory)
            self._data = np.lib.format.open_memmap(
                os.path.join(self._tmpdir, "flows.npy"), mode="w+", dtype=np.float32, shape=shape
            )
        self._have = np.zeros(int(n_frames), bool)
        self.bbox = (y0, y1, x0, x1)
        self.mode = mode
        self.reference = int(reference)
        self.flow_params = flow_params
        return self

    def close(self):
        """Release the flows (and delete the temporary file)."""
        self._data = None
        self._have = None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):  # pragma: no cover - best effort cleanup
        try:
            self.close()
        except Exception:
            pass

    # -- access ------------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        return 0 if self._data is None else self._data.shape[0]

    @property
    def nbytes(self) -> int:
        """Size of the stored flows (bytes)."""
        return 0 if self._data is None else int(self._data.nbytes)

    @property
    def path(self) -> Path | None:
        return None if self._tmpdir is None else Path(self._tmpdir) / "flows.npy"

    @property
    def complete(self) -> bool:
        if self._have is None:
            return False
        need = self._have.copy()
        if self.mode == "frame_to_frame":
            need[0] = True  # frame 0 has no incoming flow
        else:
            need[self.reference] = True
        return bool(need.all())

    def store(self, t: int, flow: np.ndarray):
        if self._data is None:
            raise InputError("FlowCache.store: allocate() the cache first.")
        self._data[int(t)] = flow
        self._have[int(t)] = True

    def flow(self, t: int) -> np.ndarray:
        """Flow (h, w, 2) of frame t (zeros for the reference frame in reference mode)."""
        if self._data is None:
            raise InputError("FlowCache: empty; run track_particles(..., cache=cache) first.")
        return np.asarray(self._data[int(t)])

    def items(self):
        """(t, flow) in the order the tracker needs them (see :func:`track_points`)."""
        T, r = self.n_frames, self.reference
        order = list(range(1, T)) if self.mode == "frame_to_frame" else list(range(r, T)) + list(range(r - 1, -1, -1))
        for t in order:
            yield t, self.flow(t)


@dataclasses.dataclass
class PointTracks:
    """Raw output of :func:`track_points`.

    positions_px : (T, N, 2) [y, x] px.
    reference_frame : rest frame index.
    bbox : flow domain (y0, y1, x0, x1) px.
    quality : (N,) in [0, 1].
    residual : (T, N) normalised photometric residual ρ_t (NaN where not computed).
    reference_info : what :func:`choose_reference_frame` reported (empty if given).
    """

    positions_px: np.ndarray
    reference_frame: int
    bbox: tuple
    quality: np.ndarray
    residual: np.ndarray
    reference_info: dict = dataclasses.field(default_factory=dict)


def resolve_reference(frames, flow_params, bbox, reference: int | None = None) -> tuple[int, dict]:
    """Reference frame: ``reference`` if given, else ``flow_params.reference_frame``, else
    :func:`core.flow.choose_reference_frame` on the bbox."""
    T = _n_frames(frames)
    r = reference if reference is not None else flow_params.reference_frame
    if r is not None:
        r = int(r)
        if not 0 <= r < T:
            raise InputError(f"Reference frame {r} is outside the video (0..{T - 1}); fix --reference-frame.")
        return r, {"method": "given", "reference_frame": r}
    from .flow import choose_reference_frame

    r, info = choose_reference_frame(frames, bbox=bbox)
    return int(r), dict(info or {})


def _disc_offsets(radius: float) -> np.ndarray:
    r = int(np.ceil(radius))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1]
    keep = oy**2 + ox**2 <= radius**2 + 1e-9
    return np.column_stack([oy[keep], ox[keep]]).astype(float)


def _bilinear(img, pts_yx):
    return ndi.map_coordinates(img, [pts_yx[..., 0], pts_yx[..., 1]], order=1, mode="nearest")


class _AffineRefiner:
    """Local affine Lucas–Kanade fit around each point (reference mode), initialised by the flow.

    For point n with rest position x0 and patch pixels p (disc of radius R, inside ``mask``),
    the dense flow u_t on the patch is replaced by its weighted least-squares affine fit
    d0 + B0 (p − x0), which is then refined by minimising, with Huber weights w,

        Σ_p w_p [ I_t(p + d + B (p − x0)) − I_ref(p) − c ]²

    over the translation d, the 2×2 matrix B and a brightness offset c (cubic-spline
    interpolation, Gauss–Newton). The point moves to x0 + d. The flow only initialises the
    fit, so its smoothing across the tissue edge (where the static background meets the
    moving tissue) does not bias the result; only tissue (``mask``) pixels count. With
    ``affine_init=False`` the correction is applied on top of the full dense flow instead.
    A correction larger than ``max_step_px`` (default: a third of the patch radius) or one
    from fewer than 12 usable pixels is rejected (the flow value is kept). The TV-L1 flow at a
    tissue corner, where static background lies on two sides, can be off by more than 1 px at
    a 4 px contraction; the refinement corrects it (measured: 0.52 → 0.11 px RMS at such a VP
    of the demo sample, where a 1 px limit kept 0.46 px).
    """

    def __init__(self, ref_img, local_pts, radius_px, mask=None, max_iter=10, max_step_px=None, tol_px=1e-3):
        self.offs = _disc_offsets(radius_px)
        self.P = local_pts[:, None, :] + self.offs[None]  # (N, M, 2)
        coef = ndi.spline_filter(np.asarray(ref_img, np.float64), order=3)
        self.Iref = ndi.map_coordinates(coef, [self.P[..., 0], self.P[..., 1]], order=3, prefilter=False,
                                        mode="nearest")
        h, w = ref_img.shape
        inside = (self.P[..., 0] >= 0) & (self.P[..., 0] <= h - 1) & (self.P[..., 1] >= 0) & (self.P[..., 1] <= w - 1)
        if mask is not None:
            inside &= ndi.map_coordinates(np.asarray(mask, float), [self.P[..., 0], self.P[..., 1]], order=0,
                                          mode="constant", cval=0.0) > 0.5
        self.W0 = inside.astype(float)
        self.usable = self.W0.sum(axis=1) >= 12
        self.max_iter = int(max_iter)
        self.max_step = float(radius_px) / 3.0 if max_step_px is None else float(max_step_px)
        self.tol = float(tol_px)
        std = np.sqrt(np.maximum((self.W0 * (self.Iref - (self.W0 * self.Iref).sum(1, keepdims=True)
                                              / np.maximum(self.W0.sum(1, keepdims=True), 1)) ** 2).sum(1)
                                 / np.maximum(self.W0.sum(1), 1), 0))
        self.ref_std = np.maximum(std, 1e-6 * max(float(np.ptp(ref_img)), 1e-12))

    def __call__(self, img, u_patch, u_centre=None, affine_init=False):
        """Correction (N, 2) px and normalised residual ρ (N,) for frame crop ``img`` and the flow
        sampled at the patch pixels ``u_patch`` (N, M, 2)."""
        from numpy.linalg import LinAlgError

        N = self.P.shape[0]
        if affine_init:
            # replace the flow on the patch by its (weighted) least-squares affine fit
            D0 = np.broadcast_to(self.offs[None], self.P.shape)
            A = np.concatenate([np.ones(D0.shape[:-1] + (1,)), D0], -1)  # (N, M, 3)
            Wt = self.W0 + 1e-9
            AtA = np.einsum("nmi,nm,nmj->nij", A, Wt, A)
            Atu = np.einsum("nmi,nm,nmk->nik", A, Wt, u_patch)
            coef_aff = np.linalg.solve(AtA, Atu)  # (N, 3, 2)
            u_patch = np.einsum("nmi,nik->nmk", A, coef_aff)
            shift0 = coef_aff[:, 0, :] - (u_centre if u_centre is not None else coef_aff[:, 0, :])
        coef = ndi.spline_filter(np.asarray(img, np.float64), order=3)
        gyi, gxi = np.gradient(np.asarray(img, np.float64))
        Q0 = self.P + u_patch
        D = np.broadcast_to(self.offs[None], self.P.shape)
        a = np.zeros((N, 7))
        active = self.usable.copy()
        r = np.zeros_like(self.Iref)
        for _ in range(self.max_iter):
            idx = np.flatnonzero(active)
            if idx.size == 0:
                break
            ai = a[idx]
            Di = D[idx]
            Q = Q0[idx] + ai[:, None, 0:2] + np.stack([ai[:, None, 2] * Di[..., 0] + ai[:, None, 3] * Di[..., 1],
                                                       ai[:, None, 4] * Di[..., 0] + ai[:, None, 5] * Di[..., 1]], -1)
            yy, xx = Q[..., 0], Q[..., 1]
            v = ndi.map_coordinates(coef, [yy, xx], order=3, prefilter=False, mode="nearest")
            gy = ndi.map_coordinates(gyi, [yy, xx], order=1, mode="nearest")
            gx = ndi.map_coordinates(gxi, [yy, xx], order=1, mode="nearest")
            W0 = self.W0[idx]
            ri = v - self.Iref[idx] - ai[:, 6:7]
            r[idx] = ri
            dev = np.abs(ri)
            scale = 1.4826 * np.nanmedian(np.where(W0 > 0, dev, np.nan), axis=1, keepdims=True)
            k = 1.345 * np.maximum(np.nan_to_num(scale, nan=1.0), 1e-12)
            w = W0 * np.where(dev <= k, 1.0, k / np.maximum(dev, 1e-300))
            J = np.stack([gy, gx, gy * Di[..., 0], gy * Di[..., 1], gx * Di[..., 0], gx * Di[..., 1],
                          -np.ones_like(gy)], -1)
            H = np.einsum("nmi,nm,nmj->nij", J, w, J)
            H += 1e-9 * np.trace(H, axis1=1, axis2=2)[:, None, None] * np.eye(7)[None] + 1e-12 * np.eye(7)[None]
            b = np.einsum("nmi,nm,nm->ni", J, w, ri)
            try:
                step = np.linalg.solve(H, b[..., None])[..., 0]
            except LinAlgError:
                break
            a[idx] -= step
            active[idx[np.hypot(step[:, 0], step[:, 1]) < self.tol]] = False
        delta = a[:, 0:2].copy()
        if affine_init:
            delta = delta + shift0
        bad = ~self.usable | ~np.isfinite(delta).all(axis=1) | (np.hypot(delta[:, 0], delta[:, 1]) > self.max_step)
        delta[bad] = 0.0
        wsum = np.maximum(self.W0.sum(1), 1)
        rc = np.where(self.W0 > 0, r, 0.0)
        mean_r = rc.sum(1) / wsum
        rho = np.sqrt((self.W0 * (rc - mean_r[:, None]) ** 2).sum(1) / wsum) / self.ref_std
        return delta, rho, bad


def track_points(
    frames,
    points_yx,
    flow_params=None,
    bbox=None,
    *,
    reference: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cache: FlowCache | None = None,
    quality: bool = True,
    quality_radius_px: float = 5.0,
    refine: bool = True,
    refine_radius_px: float = 20.0,
    mask=None,
) -> PointTracks:
    """Positions of points ``(N, 2)`` [y, x] px (at rest, in the reference frame) in every frame.

    ``refine`` (reference mode only; True, False or a boolean (N,) selection of the points to
    refine): replace the flow at each point by a local affine Lucas–Kanade fit, initialised by
    the flow, on a disc of ``refine_radius_px`` restricted to ``mask`` (bool (Y, X) image, e.g.
    the ROI mask: pixels outside — background across the tissue edge — are ignored), see
    :class:`_AffineRefiner`. This removes the smoothing bias of the dense flow near the tissue
    edge (measured in docs/tracking.md).

    ``frames`` is any (T, Y, X) array-like (read frame by frame). ``bbox`` = (y0, y1, x0, x1)
    px is the flow domain (default: the points' bbox + ``flow_params.roi_margin_px``). A
    ``cache`` that is already complete for this bbox is reused instead of computing the flow.
    ``progress(done, total)`` is forwarded to the flow; raising from it cancels.
    """
    from .flow import FlowParams, iter_flows, sample_flow

    fp = flow_params if flow_params is not None else FlowParams()
    if isinstance(fp, dict):
        fp = FlowParams.from_dict(fp)
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    if pts.shape[0] == 0:
        raise InputError("No points to track; place virtual particles (or a grid) first.")
    if not np.all(np.isfinite(pts)):
        raise InputError("Some points to track have NaN/infinite coordinates.")
    T = _n_frames(frames)
    if T < 2:
        raise InputError(f"Tracking needs at least 2 frames, the video has {T}.")
    Y, X = _frame_shape(frames)
    if (pts[:, 0] < 0).any() or (pts[:, 0] > Y - 1).any() or (pts[:, 1] < 0).any() or (pts[:, 1] > X - 1).any():
        bad = pts[(pts[:, 0] < 0) | (pts[:, 0] > Y - 1) | (pts[:, 1] < 0) | (pts[:, 1] > X - 1)][0]
        raise InputError(f"Point [y={bad[0]:.1f}, x={bad[1]:.1f}] px lies outside the {Y} x {X} px frame.")
    if bbox is None:
        bbox = roi_bbox(pts, (Y, X), margin_px=fp.roi_margin_px)
    else:
        bbox = tuple(int(v) for v in bbox)
        y0, y1, x0, x1 = bbox
        if not (0 <= y0 < y1 <= Y and 0 <= x0 < x1 <= X):
            raise InputError(f"Flow bbox {bbox} is not inside the {Y} x {X} px frame.")
    y0, y1, x0, x1 = bbox
    off = np.array([y0, x0], float)
    local = pts - off
    if (local[:, 0] < 0).any() or (local[:, 0] > y1 - y0 - 1).any() or (local[:, 1] < 0).any() or (local[:, 1] > x1 - x0 - 1).any():
        raise InputError(f"Some points lie outside the flow bbox {bbox}; enlarge the ROI or its margin.")

    use_cache = cache is not None and cache.complete and cache.bbox == tuple(bbox) and cache.n_frames == T \
        and cache.mode == fp.mode and (reference is None or cache.reference == reference) \
        and (fp.reference_frame is None or cache.reference == fp.reference_frame)
    if use_cache:
        r, rinfo = cache.reference, {"method": "cache", "reference_frame": cache.reference}
        source = cache.items()
    else:
        r, rinfo = resolve_reference(frames, fp, bbox, reference)
        if cache is not None:
            cache.allocate(T, bbox, fp.mode, r, fp.to_dict())
        source = iter_flows(frames, fp, bbox=bbox, reference=r, progress=progress)

    N = pts.shape[0]
    pos = np.full((T, N, 2), np.nan)
    pos[r] = pts
    residual = np.full((T, N), np.nan)
    h, w = y1 - y0, x1 - x0
    offs = _disc_offsets(quality_radius_px) if quality else None
    ref_img = _crop(frames, r, bbox)
    if quality:
        patch_ref = local[:, None, :] + offs[None]  # (N, M, 2)
        ref_vals = _bilinear(ref_img, patch_ref)
        ref_std = ref_vals.std(axis=1)
        floor = 1e-6 * max(float(np.ptp(ref_img)), 1e-12)
        ref_std = np.maximum(ref_std, floor)

    refiner = None
    sel = np.ones(N, bool) if np.ndim(refine) == 0 else np.asarray(refine, bool).reshape(N)
    if np.ndim(refine) == 0 and not refine:
        sel[:] = False
    if sel.any() and fp.mode == "reference":
        m_local = None
        if mask is not None:
            mk = np.asarray(mask, bool)
            if mk.shape != (Y, X):
                raise InputError(f"Refinement mask has shape {mk.shape}, expected the frame shape {(Y, X)}.")
            m_local = mk[y0:y1, x0:x1]
        refiner = _AffineRefiner(ref_img, local[sel], refine_radius_px, m_local)
        if cache is not None:
            cache.frames = frames
            cache.mask = mask
            cache.refine_radius_px = float(refine_radius_px)
    n_refined = np.zeros(N, int)

    def measure(t, flow_or_none, cur_local, delta=None, img=None):
        if not quality:
            return
        if img is None:
            img = _crop(frames, t, bbox)
        if flow_or_none is not None:
            flat = patch_ref.reshape(-1, 2)
            u = sample_flow(flow_or_none, flat, order=1).reshape(patch_ref.shape)
            target = patch_ref + u
            if delta is not None:
                target = target + delta[:, None, :]
        else:
            target = cur_local[:, None, :] + offs[None]
        vals = _bilinear(img, target)
        residual[t] = (vals - ref_vals).std(axis=1) / ref_std

    f2f_back: dict[int, np.ndarray] = {}
    if fp.mode == "reference":
        for t, flow in source:
            flow = np.asarray(flow, np.float32)
            if cache is not None and not use_cache:
                cache.store(t, flow)
            pos[t] = pts + sample_flow(flow, local, order=3)
            delta = None
            img = _crop(frames, t, bbox) if t != r and (refiner is not None or quality) else None
            if t != r and refiner is not None:
                up = sample_flow(flow, refiner.P.reshape(-1, 2), order=3).reshape(refiner.P.shape)
                d_sel, _rho, bad = refiner(img, up, u_centre=pos[t][sel] - pts[sel], affine_init=True)
                delta = np.zeros((N, 2))
                delta[sel] = d_sel
                pos[t] += delta
                n_refined[sel] += ~bad
            if t != r:
                measure(t, flow, None, delta, img)
    else:
        cur = local.copy()
        for t, flow in source:
            flow = np.asarray(flow, np.float32)
            if cache is not None and not use_cache:
                cache.store(t, flow)
            if t <= r:
                f2f_back[t] = flow
            else:
                cur = cur + sample_flow(flow, _clip_local(cur, h, w), order=3)
                pos[t] = cur + off
                measure(t, None, cur)
        cur = local.copy()
        for t in range(r, 0, -1):  # x_{t-1} + u_t(x_{t-1}) = x_t
            cur = _step_back(f2f_back[t], cur, h, w)
            pos[t - 1] = cur + off
            measure(t - 1, None, cur)
    if np.isnan(pos).any():
        missing = sorted(set(np.nonzero(np.isnan(pos).any(axis=(1, 2)))[0].tolist()))
        raise InputError(f"The flow did not cover frame(s) {missing[:10]}; the flow backend stopped early.")

    q = np.ones(N)
    if quality:
        with np.errstate(invalid="ignore"):
            rho90 = np.nanpercentile(residual, 90, axis=0) if np.isfinite(residual).any() else np.zeros(N)
        rho90 = np.nan_to_num(rho90, nan=0.0)
        q = 1.0 / (1.0 + (rho90 / _RHO0) ** 2)
    lp = pos - off
    outside = ((lp[..., 0] < 0) | (lp[..., 0] > h - 1) | (lp[..., 1] < 0) | (lp[..., 1] > w - 1)).any(axis=0)
    q[outside] = 0.0
    return PointTracks(positions_px=pos, reference_frame=r, bbox=tuple(bbox), quality=q, residual=residual,
                       reference_info=rinfo)


def _clip_local(p, h, w):
    return np.column_stack([np.clip(p[:, 0], 0, h - 1), np.clip(p[:, 1], 0, w - 1)])


def _step_back(flow, cur, h, w):
    """Frame-to-frame mode: solve x_{t-1} + u_t(x_{t-1}) = x_t for x_{t-1} (fixed point, local px)."""
    from .flow import sample_flow

    prev = cur - sample_flow(flow, _clip_local(cur, h, w), order=3)
    for _ in range(20):
        nxt = cur - sample_flow(flow, _clip_local(prev, h, w), order=3)
        done = np.max(np.abs(nxt - prev)) < 1e-4
        prev = nxt
        if done:
            break
    return prev


def track_particles(
    frames,
    points_yx,
    flow_params=None,
    fps: float | None = None,
    pixel_size_um: float | None = None,
    axis_yx=(0.0, 1.0),
    bbox=None,
    *,
    track_id=None,
    row=None,
    col=None,
    reference: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    cache: FlowCache | None = None,
    quality: bool = True,
    quality_radius_px: float = 5.0,
    refine: bool = True,
    refine_radius_px: float = 20.0,
    mask=None,
) -> Tracks:
    """Track virtual particles through the video; return :class:`Tracks`.

    Parameters
    ----------
    frames : (T, Y, X) array-like.
    points_yx : (N, 2) rest positions [y, x] px in the reference frame (e.g.
        ``ParticleGrid.positions_px``), or a :class:`~.particles.ParticleGrid` (its ids, rows and
        columns are then used).
    flow_params : :class:`core.flow.FlowParams` (method, mode, reference frame, margin).
    fps : frames/s; pixel_size_um : µm/px (both required: Tracks carry physical units).
    axis_yx : tissue axis (unit vector left → right pillar).
    bbox : flow domain (y0, y1, x0, x1) px; default points' bbox + margin.
    track_id, row, col : (N,) labels (default 0..N−1 and −1).
    reference : reference frame (overrides ``flow_params.reference_frame``).
    progress, cache, quality, quality_radius_px, refine, refine_radius_px, mask : see
        :func:`track_points` (pass the ROI mask as ``mask`` so the refinement ignores background).
    """
    from .particles import ParticleGrid

    if isinstance(points_yx, ParticleGrid):
        grid = points_yx
        points_yx = grid.positions_px
        track_id = grid.track_id if track_id is None else track_id
        row = grid.row if row is None else row
        col = grid.col if col is None else col
    if not fps or fps <= 0:
        from .errors import MetadataError

        raise MetadataError("Tracking needs the frame rate; pass --fps (frames/s) or set it in the session.")
    if not pixel_size_um or pixel_size_um <= 0:
        from .errors import MetadataError

        raise MetadataError("Tracking needs the pixel size; pass --pixel-size (µm/px) or set it in the session.")
    res = track_points(frames, points_yx, flow_params, bbox, reference=reference, progress=progress, cache=cache,
                       quality=quality, quality_radius_px=quality_radius_px, refine=refine,
                       refine_radius_px=refine_radius_px, mask=mask)
    N = res.positions_px.shape[1]
    return Tracks(
        positions_px=res.positions_px,
        track_id=np.arange(N) if track_id is None else track_id,
        row=np.full(N, -1) if row is None else row,
        col=np.full(N, -1) if col is None else col,
        fps=float(fps), pixel_size_um=float(pixel_size_um), axis_yx=np.asarray(axis_yx, float),
        reference_frame=res.reference_frame, quality=res.quality,
    )


def retrack(cache: FlowCache, points_yx) -> np.ndarray:
    """Positions (T, N, 2) px of new/moved points (rest positions in the reference frame)
    from the flows kept in ``cache`` (no flow is recomputed). When the run used the affine
    refinement, the same refinement is applied (it reads the frames the cache refers to), so
    re-tracked points equal what :func:`track_points` gives for them."""
    from .flow import sample_flow

    if cache is None or not cache.complete:
        raise InputError("retrack: the flow cache is empty or incomplete; track once with cache=FlowCache().")
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    y0, y1, x0, x1 = cache.bbox
    h, w = y1 - y0, x1 - x0
    off = np.array([y0, x0], float)
    local = pts - off
    if (local[:, 0] < 0).any() or (local[:, 0] > h - 1).any() or (local[:, 1] < 0).any() or (local[:, 1] > w - 1).any():
        raise InputError(f"retrack: some points lie outside the cached flow domain {cache.bbox} (y0, y1, x0, x1 px); "
                         "track again with a larger ROI.")
    T, r = cache.n_frames, cache.reference
    pos = np.empty((T, pts.shape[0], 2))
    pos[r] = pts
    if cache.mode == "reference":
        refiner = None
        if cache.frames is not None and cache.refine_radius_px:
            m = None if cache.mask is None else np.asarray(cache.mask, bool)[y0:y1, x0:x1]
            refiner = _AffineRefiner(_crop(cache.frames, r, cache.bbox), local, cache.refine_radius_px, m)
        for t in range(T):
            if t != r:
                flow = cache.flow(t)
                pos[t] = pts + sample_flow(flow, local, order=3)
                if refiner is not None:
                    up = sample_flow(flow, refiner.P.reshape(-1, 2), order=3).reshape(refiner.P.shape)
                    delta, _rho, _bad = refiner(_crop(cache.frames, t, cache.bbox), up, u_centre=pos[t] - pts,
                                                affine_init=True)
                    pos[t] += delta
        return pos
    cur = local.copy()
    for t in range(r + 1, T):
        cur = cur + sample_flow(cache.flow(t), _clip_local(cur, h, w), order=3)
        pos[t] = cur + off
    cur = local.copy()
    for t in range(r, 0, -1):
        cur = _step_back(cache.flow(t), cur, h, w)
        pos[t - 1] = cur + off
    return pos
