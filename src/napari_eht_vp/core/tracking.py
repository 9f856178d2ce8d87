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

Refinement
----------
In reference mode each particle's flow value is replaced by a robust local affine
Lucas–Kanade registration of a disc of ``refine_radius_px`` (20 px) around it, restricted to
``mask`` (the ROI: background across the tissue edge does not count) and initialised by the
least-squares affine fit of the flow on the disc (:class:`~.registration.PatchRegistration`,
all particles of a frame in one compiled kernel). The flow only initialises the fit, so its
smoothing across the tissue edge does not bias the result. A correction that moves the
translation more than a third of the radius, or one from fewer than 12 usable pixels, is
rejected (the flow value is kept). Measured effect: docs/tracking.md.

Re-tracking without recomputing the flow
----------------------------------------
Pass a :class:`~.flow.cache.FlowCache` to :func:`track_particles` to keep every frame's flow
(bbox only), then :func:`retrack` tracks moved/added particles through the same loop without
recomputing any flow (see the cache for its memory cost).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .errors import InputError, require_positive
from .flow.cache import FlowCache
from .frames import frame_shape, n_frames, read_frame
from .geometry import disc_offsets, roi_bbox
from .tracks import Tracks

__all__ = [
    "DOUBTFUL_QUALITY", "FlowCache", "PointTracks", "track_points", "track_particles", "retrack",
    "resolve_reference",
]

#: particles with a quality score below this are flagged as doubtful
DOUBTFUL_QUALITY = 0.5
_RHO0 = 0.5


@dataclasses.dataclass
class PointTracks:
    """Raw output of :func:`track_points`.

    positions_px : (T, N, 2) [y, x] px.
    reference_frame : rest frame index.
    bbox : flow domain (y0, y1, x0, x1) px.
    quality : (N,) in [0, 1].
    residual : (T, N) normalised photometric residual ρ_t (NaN where not computed).
    reference_info : what :func:`choose_reference_frame` reported (empty if given).
    refined : (N,) number of frames in which the refinement was accepted.
    flow_downsample : the factor the flow was solved at (:meth:`FlowParams.resolved_downsample`;
        None when the flows came from a cache).
    """

    positions_px: np.ndarray
    reference_frame: int
    bbox: tuple
    quality: np.ndarray
    residual: np.ndarray
    reference_info: dict = dataclasses.field(default_factory=dict)
    refined: np.ndarray | None = None
    flow_downsample: int | None = None


def resolve_reference(frames, flow_params, bbox, reference: int | None = None) -> tuple[int, dict]:
    """Reference frame: ``reference`` if given, else ``flow_params.reference_frame``, else
    :func:`core.flow.choose_reference_frame` on the bbox."""
    T = n_frames(frames)
    r = reference if reference is not None else flow_params.reference_frame
    if r is not None:
        r = int(r)
        if not 0 <= r < T:
            raise InputError(f"Reference frame {r} is outside the video (0..{T - 1}); give a reference_frame in "
                             "that range.", param="reference_frame")
        return r, {"method": "given", "reference_frame": r}
    from .flow import choose_reference_frame

    r, info = choose_reference_frame(frames, bbox=bbox)
    return int(r), dict(info or {})


def _inside(local, h, w) -> np.ndarray:
    return (local[:, 0] >= 0) & (local[:, 0] <= h - 1) & (local[:, 1] >= 0) & (local[:, 1] <= w - 1)


def _selection(refine, N) -> np.ndarray:
    if np.ndim(refine) == 0:
        return np.full(N, bool(refine))
    return np.asarray(refine, bool).reshape(N)


class _Quality:
    """Photometric residual ρ_t of a disc of ``radius_px`` around every point (module docs)."""

    def __init__(self, ref_img, local, radius_px):
        from scipy import ndimage as ndi

        self._ndi = ndi
        self.offs = disc_offsets(radius_px)
        self.patch = local[:, None, :] + self.offs[None]  # (N, M, 2)
        self.ref_vals = self._sample(ref_img, self.patch)
        floor = 1e-6 * max(float(np.ptp(ref_img)), 1e-12)
        self.ref_std = np.maximum(self.ref_vals.std(axis=1), floor)

    def _sample(self, img, pts):
        return self._ndi.map_coordinates(img, [pts[..., 0], pts[..., 1]], order=1, mode="nearest")

    def reference_mode(self, img, flow, delta=None, affine=None):
        """Residual with the pixels moved by the flow (plus the refinement's correction
        ``delta``), or — where ``affine`` (N, 6) [dy, dx, Byy, Byx, Bxy, Bxx] is finite — by the
        registered local affine motion of the point."""
        from .flow import sample_flow

        use = np.isfinite(affine).all(axis=1) if affine is not None else np.zeros(self.patch.shape[0], bool)
        target = np.empty(self.patch.shape)
        rest = ~use
        if rest.any():  # the flow only where no registered motion replaces it
            patch = self.patch[rest]
            target[rest] = patch + sample_flow(flow, patch.reshape(-1, 2), order=1).reshape(patch.shape)
            if delta is not None:
                target[rest] += delta[rest][:, None, :]
        if affine is not None:
            if use.any():
                a = affine[use]
                o = self.offs[None]
                warp = np.stack([a[:, None, 0] + a[:, None, 2] * o[..., 0] + a[:, None, 3] * o[..., 1],
                                 a[:, None, 1] + a[:, None, 4] * o[..., 0] + a[:, None, 5] * o[..., 1]], -1)
                target[use] = self.patch[use] + warp
        return (self._sample(img, target) - self.ref_vals).std(axis=1) / self.ref_std

    def rigid(self, img, cur_local):
        target = cur_local[:, None, :] + self.offs[None]
        return (self._sample(img, target) - self.ref_vals).std(axis=1) / self.ref_std


class _prefetched:
    """Iterate ``source`` in a worker thread, one item ahead of the consumer (the flow of frame
    t + 1 is solved while frame t is registered: both are compiled code that releases the GIL,
    so two cores work at once; the items and their order are unchanged). An exception raised in
    ``source`` (e.g. a progress callback cancelling) is re-raised by ``next``; closing the
    iterator (or dropping it) stops the worker after its current item. The video readers
    serialise their own frame access (core.video)."""

    _END = object()

    def __init__(self, source, depth: int = 1):
        import queue
        import threading

        self._q = queue.Queue(maxsize=max(1, int(depth)))
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._work, args=(iter(source),), name="eht-vp-flow", daemon=True)
        self._thread.start()

    def _put(self, item) -> bool:
        import queue

        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _work(self, it):
        try:
            for item in it:
                if not self._put((item, None)):
                    break
        except BaseException as exc:  # handed to the consumer
            self._put((None, exc))
            return
        finally:
            close = getattr(it, "close", None)
            if close is not None and self._stop.is_set():
                close()
        self._put((self._END, None))

    def __iter__(self):
        return self

    def __next__(self):
        if self._done:
            raise StopIteration
        item, exc = self._q.get()
        if exc is not None:
            self._done = True
            self._thread.join()
            raise exc
        if item is self._END:
            self._done = True
            self._thread.join()
            raise StopIteration
        return item

    def close(self):
        self._stop.set()
        self._done = True

    def __del__(self):
        self._stop.set()


def _advect(source, frames, pts, bbox, r, mode, *, store=None, refine_sel=None, refine_radius_px=20.0,
            mask_local=None, quality_radius_px=None):
    """The tracking loop shared by :func:`track_points` and :func:`retrack`.

    ``source`` yields (t, flow) in the order of :func:`core.flow.iter_flows`; ``store(t, flow)``
    (optional) keeps each flow. Returns (positions (T, N, 2), residual (T, N), refined (N,)).
    """
    from .flow import sample_flow

    T = n_frames(frames)
    y0, y1, x0, x1 = bbox
    h, w = y1 - y0, x1 - x0
    off = np.array([y0, x0], float)
    local = pts - off
    N = pts.shape[0]
    pos = np.full((T, N, 2), np.nan)
    pos[r] = pts
    residual = np.full((T, N), np.nan)
    refined = np.zeros(N, int)
    need_ref = quality_radius_px is not None or (refine_sel is not None and refine_sel.any() and mode == "reference")
    ref_img = read_frame(frames, r, bbox) if need_ref else None
    qual = _Quality(ref_img, local, quality_radius_px) if quality_radius_px is not None else None
    reg = None
    sel = refine_sel
    if mode == "reference" and sel is not None and sel.any():
        from .registration import PatchRegistration

        reg = PatchRegistration(ref_img, local[sel], refine_radius_px, model="affine", mask=mask_local)

    if mode == "reference":
        if reg is not None:  # the next frame's flow is solved while this frame is registered
            source = _prefetched(source)
        try:
            warm = None  # (frame, flow fit, registration parameters, ok) of the previous frame
            # where every point is registered the flow at the point is only a fallback: bilinear is
            # enough (bicubic would spline-filter the whole field every frame)
            order = 1 if (reg is not None and sel.all()) else 3
            for t, flow in source:
                flow = np.asarray(flow, np.float32)
                if store is not None:
                    store(t, flow)
                pos[t] = pts + sample_flow(flow, local, order=order)
                if t == r:
                    continue
                img = read_frame(frames, t, bbox) if (reg is not None or qual is not None) else None
                delta = affine = None
                if reg is not None:
                    fit = reg.initial_from_flow(flow)
                    if warm is not None and abs(t - warm[0]) == 1:
                        # warm start: the neighbouring frame's solution moved by the change of the flow
                        # (only where that solution stayed well inside the accepted step from its flow)
                        init = np.where(warm[3][:, None], warm[2] + (fit - warm[1]), fit)
                    else:
                        init = fit
                    res = reg(img, init)
                    agree = np.hypot(*(res.params[:, :2] - fit[:, :2]).T) < 0.5 * reg.max_step_px
                    warm = (t, fit, res.params, res.ok & agree)
                    delta = np.zeros((N, 2))
                    delta[sel] = np.where(res.ok[:, None], res.shift_px - (pos[t][sel] - pts[sel]), 0.0)
                    affine = np.full((N, 6), np.nan)
                    affine[sel] = np.where(res.ok[:, None], res.params[:, :6], np.nan)
                    pos[t] += delta
                    refined[sel] += res.ok
                if qual is not None:
                    residual[t] = qual.reference_mode(img, flow, delta, affine)
        finally:
            if isinstance(source, _prefetched):
                source.close()
        return pos, residual, refined

    back: dict[int, np.ndarray] = {}
    cur = local.copy()
    for t, flow in source:
        flow = np.asarray(flow, np.float32)
        if store is not None:
            store(t, flow)
        if t <= r:
            back[t] = flow
        else:
            cur = cur + sample_flow(flow, _clip_local(cur, h, w), order=3)
            pos[t] = cur + off
            if qual is not None:
                residual[t] = qual.rigid(read_frame(frames, t, bbox), cur)
    cur = local.copy()
    for t in range(r, 0, -1):  # x_{t-1} + u_t(x_{t-1}) = x_t
        if t not in back:
            break
        cur = _step_back(back.pop(t), cur, h, w)
        pos[t - 1] = cur + off
        if qual is not None:
            residual[t - 1] = qual.rigid(read_frame(frames, t - 1, bbox), cur)
    return pos, residual, refined


def track_points(
    frames,
    points_yx,
    flow_params=None,
    *,
    bbox=None,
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
    refine): replace the flow at each point by a local affine Lucas–Kanade registration,
    initialised by the flow, on a disc of ``refine_radius_px`` restricted to ``mask`` (bool
    (Y, X) image, e.g. the ROI mask: pixels outside — background across the tissue edge — are
    ignored); see the module docstring.

    ``frames`` is any (T, Y, X) array-like (read frame by frame). ``bbox`` = (y0, y1, x0, x1)
    px is the flow domain (default: the points' bbox + ``flow_params.roi_margin_px``). A
    ``cache`` that is already complete for this bbox is reused instead of computing the flow.
    ``progress(done, total)`` is forwarded to the flow; raising from it cancels.
    """
    from .flow import FlowParams, iter_flows

    fp = flow_params if flow_params is not None else FlowParams()
    if isinstance(fp, dict):
        fp = FlowParams.from_dict(fp)
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    if pts.shape[0] == 0:
        raise InputError("No points to track; place virtual particles (or a grid) first.")
    if not np.all(np.isfinite(pts)):
        raise InputError("Some points to track have NaN/infinite coordinates.")
    T = n_frames(frames)
    if T < 2:
        raise InputError(f"Tracking needs at least 2 frames, the video has {T}.")
    Y, X = frame_shape(frames)
    out = ~_inside(pts, Y, X)
    if out.any():
        bad = pts[out][0]
        raise InputError(f"Point [y={bad[0]:.1f}, x={bad[1]:.1f}] px lies outside the {Y} x {X} px frame.")
    if bbox is None:
        bbox = roi_bbox(pts, (Y, X), margin_px=fp.roi_margin_px)
    else:
        bbox = tuple(int(v) for v in bbox)
        y0, y1, x0, x1 = bbox
        if not (0 <= y0 < y1 <= Y and 0 <= x0 < x1 <= X):
            raise InputError(f"Flow bbox {bbox} is not inside the {Y} x {X} px frame.")
    y0, y1, x0, x1 = bbox
    if not _inside(pts - np.array([y0, x0], float), y1 - y0, x1 - x0).all():
        raise InputError(f"Some points lie outside the flow bbox {bbox}; enlarge the ROI or its margin.")

    want_ref = reference if reference is not None else fp.reference_frame
    use_cache = cache is not None and cache.matches(T, bbox, fp.mode, want_ref, fp.to_dict())
    store = None
    if use_cache:
        r, rinfo = cache.reference, {"method": "cache", "reference_frame": cache.reference}
        source = cache.items()
    else:
        r, rinfo = resolve_reference(frames, fp, bbox, reference)
        if cache is not None:
            cache.allocate(T, bbox, fp.mode, r, fp.to_dict())
            store = cache.store
        source = None

    N = pts.shape[0]
    sel = _selection(refine, N)
    flow_info: dict = {"downsample": None} if use_cache else {}
    if source is None:
        # a flow that only initialises the registration of every point may be solved coarser
        source = iter_flows(frames, fp, bbox=bbox, reference=r, progress=progress, info=flow_info,
                            initialises=bool(sel.all()) and fp.mode == "reference")
    m_local = None
    if sel.any() and fp.mode == "reference" and mask is not None:
        mk = np.asarray(mask, bool)
        if mk.shape != (Y, X):
            raise InputError(f"Refinement mask has shape {mk.shape}, expected the frame shape {(Y, X)}.")
        m_local = mk[y0:y1, x0:x1]
    if cache is not None:
        cache.frames = frames
        cache.mask = mask if sel.any() else None
        cache.refine_radius_px = float(refine_radius_px) if sel.any() and fp.mode == "reference" else None
    pos, residual, refined = _advect(source, frames, pts, bbox, r, fp.mode, store=store, refine_sel=sel,
                                     refine_radius_px=refine_radius_px, mask_local=m_local,
                                     quality_radius_px=quality_radius_px if quality else None)
    if np.isnan(pos).any():
        missing = sorted(set(np.nonzero(np.isnan(pos).any(axis=(1, 2)))[0].tolist()))
        raise InputError(f"The flow did not cover frame(s) {missing[:10]}; the flow backend stopped early.")

    q = np.ones(N)
    if quality:
        with np.errstate(invalid="ignore"):
            rho90 = np.nanpercentile(residual, 90, axis=0) if np.isfinite(residual).any() else np.zeros(N)
        rho90 = np.nan_to_num(rho90, nan=0.0)
        q = 1.0 / (1.0 + (rho90 / _RHO0) ** 2)
    lp = pos - np.array([y0, x0], float)
    outside = ((lp[..., 0] < 0) | (lp[..., 0] > y1 - y0 - 1) | (lp[..., 1] < 0) | (lp[..., 1] > x1 - x0 - 1)).any(axis=0)
    q[outside] = 0.0
    return PointTracks(positions_px=pos, reference_frame=r, bbox=tuple(bbox), quality=q, residual=residual,
                       reference_info=rinfo, refined=refined, flow_downsample=flow_info.get("downsample"))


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
    *,
    fps: float | None = None,
    pixel_size_um: float | None = None,
    axis_yx=(0.0, 1.0),
    bbox=None,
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
    points_yx : (N, 2) rest positions [y, x] px in the reference frame, or a
        :class:`~.particles.ParticleGrid` (its ids, rows and columns are then used).
    flow_params : :class:`core.flow.FlowParams` (method, mode, reference frame, margin).
    fps : frames/s; pixel_size_um : µm/px (both required: Tracks carry physical units).
    axis_yx : tissue axis (unit vector left → right pillar).
    bbox : flow domain (y0, y1, x0, x1) px; default points' bbox + margin.
    track_id, row, col : (N,) labels (default 0..N−1 and −1).
    reference : reference frame (overrides ``flow_params.reference_frame``).
    progress, cache, quality, quality_radius_px, refine, refine_radius_px, mask : see
        :func:`track_points` (pass the ROI mask as ``mask`` so the refinement ignores background).
    """
    if hasattr(points_yx, "positions_px") and hasattr(points_yx, "track_id"):  # a ParticleGrid
        grid = points_yx
        points_yx = grid.positions_px
        track_id = grid.track_id if track_id is None else track_id
        row = grid.row if row is None else row
        col = grid.col if col is None else col
    fps = require_positive(fps, param="fps", what="frame rate (frames/s)", needed_by="Tracking")
    pixel_size_um = require_positive(pixel_size_um, param="pixel_size_um", what="pixel size (µm/px)",
                                     needed_by="Tracking")
    res = track_points(frames, points_yx, flow_params, bbox=bbox, reference=reference, progress=progress, cache=cache,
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
    from the flows kept in ``cache`` (no flow is recomputed). The same loop as
    :func:`track_points` runs on the cached flows, with the same refinement (it reads the frames
    the cache refers to), so re-tracked points equal what :func:`track_points` gives for them."""
    if cache is None or not cache.complete:
        raise InputError("retrack: the flow cache is empty or incomplete; track once with cache=FlowCache().")
    pts = np.asarray(points_yx, float).reshape(-1, 2)
    y0, y1, x0, x1 = cache.bbox
    if not _inside(pts - np.array([y0, x0], float), y1 - y0, x1 - x0).all():
        raise InputError(f"retrack: some points lie outside the cached flow domain {cache.bbox} (y0, y1, x0, x1 px); "
                         "track again with a larger ROI.")
    refine = cache.mode == "reference" and bool(cache.refine_radius_px) and cache.frames is not None
    if cache.frames is None and cache.mode == "reference" and cache.refine_radius_px:
        raise InputError("retrack: the cache does not refer to the frames its flows came from; pass them with "
                         "cache.frames = frames.")
    frames = cache.frames if cache.frames is not None else _FrameCount(cache.n_frames)
    m = None if cache.mask is None else np.asarray(cache.mask, bool)[y0:y1, x0:x1]
    pos, _res, _ref = _advect(cache.items(), frames, pts, cache.bbox, cache.reference, cache.mode,
                              refine_sel=np.full(pts.shape[0], refine),
                              refine_radius_px=cache.refine_radius_px or 20.0, mask_local=m)
    return pos


class _FrameCount:
    """Stand-in for the frames when only their number is needed (no refinement, no quality)."""

    def __init__(self, n):
        self.shape = (int(n), 0, 0)
