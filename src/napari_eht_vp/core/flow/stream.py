"""Flow over a whole recording, streamed frame by frame, and the choice of the rest frame.

* :func:`iter_flows` yields the flow of every frame, one at a time, reading frames lazily
  from any (T, Y, X) array-like (numpy array, memmap, dask array, :class:`Video`), cropped to
  a bounding box **before** anything else is done with them. Only two flows (the current and
  the warm start) are alive at any time.
* :func:`choose_reference_frame` picks a frame at rest (the quietest point of the longest quiet
  stretch of a cheap motion signal) and warns with :class:`RestFrameWarning` when the
  recording does not start at rest.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator

import cv2
import numpy as np

from ..errors import InputError, RestFrameWarning
from ..frames import as_frames, read_frame
from ..geometry import check_bbox
from .compute import compute_flow
from .opencv_backends import robust_range
from .params import FlowParams
from .tvl1 import tvl1_flow


def iter_flows(frames, params: FlowParams | None = None, bbox=None, reference: int | None = None,
               progress: Callable[[int, int], object] | None = None, *,
               info: dict | None = None, warm_start: bool = True,
               initialises: bool = False) -> Iterator[tuple[int, np.ndarray]]:
    """Stream the flow of every frame of a recording.

    Parameters
    ----------
    frames : (T, Y, X) array-like
        Read one frame at a time (``frames[t]``); may be a memmap, dask array or ``Video``.
    params : FlowParams
        Backend and mode (``"reference"`` or ``"frame_to_frame"``).
    bbox : (y0, y1, x0, x1), optional
        Half-open box (px) the flow is computed on (e.g.
        :func:`bbox_from_points(roi, shape, params.roi_margin_px) <bbox_from_points>`);
        None = whole frame. Flows are in bbox coordinates.
    reference : int, optional
        Reference (rest) frame; default ``params.reference_frame``, and if that is None too
        :func:`choose_reference_frame`. Ignored in ``frame_to_frame`` mode.
    progress : callable(done, total), optional
        Called after each flow; an exception raised there cancels the iteration.
    initialises : bool, keyword only
        The flows only initialise a registration of every tracked point: with
        ``params.downsample = None`` they may then be solved on a coarser grid
        (:meth:`FlowParams.resolved_downsample`).
    info : dict, optional, keyword only
        Filled with ``reference_frame``, ``value_range``, ``bbox``, ``mode``, ``method``,
        ``downsample`` (the factor used), ``iterations`` ({t: TV-L1 inner iterations}), ``residuals`` ({t: TV-L1 data residual,
        0–255 units}), ``restarts`` (frames whose warm start was redone with the full
        pyramid / cold because its residual jumped) and ``reference_info`` (when chosen automatically).

    Yields
    ------
    (t, flow) with flow (h, w, 2) float32 (dy, dx px) on the bbox grid.
    Reference mode: flow from the reference frame r to t, in the order r, r+1, …, T−1,
    r−1, …, 0 (flow(r) = 0); each solve is warm-started from the neighbouring frame's flow
    (the first one on each side from a cold start). Frame-to-frame mode: flow from t−1 to t
    on frame t−1's grid, for t = 1 … T−1, warm-started from the previous pair.
    """
    p = FlowParams() if params is None else params
    if not isinstance(p, FlowParams):
        raise InputError(f"iter_flows: params must be a FlowParams, got {type(p).__name__}.")
    p.validate()
    frames, shape = as_frames(frames)
    T = shape[0]
    box = check_bbox(bbox, shape[1:])
    record = info if info is not None else {}
    factor = p.resolved_downsample((box[1] - box[0], box[3] - box[2]), initialises=initialises)
    record.update(mode=p.mode, method=p.method, bbox=box, iterations={}, warm_start=bool(warm_start),
                  downsample=factor)
    if p.mode == "frame_to_frame":
        if T < 2:
            raise InputError("Frame-to-frame flow needs at least 2 frames.")
        return _iter_frame_to_frame(frames, T, box, p, progress, record)
    ref = reference if reference is not None else p.reference_frame
    if ref is None:
        ref, rinfo = choose_reference_frame(frames, box)
        record["reference_info"] = rinfo
    if not (isinstance(ref, (int, np.integer)) and 0 <= int(ref) < T):
        raise InputError(f"Reference frame {ref!r} is not a frame index of this {T}-frame recording "
                         f"(valid: 0 … {T - 1}).")
    return _iter_reference(frames, T, box, int(ref), p, progress, record)


def _value_range(img, params: FlowParams):
    if params.method == "tvl1":
        lo, hi = float(img.min()), float(img.max())
        return (lo, hi if hi > lo else lo + 1.0)
    return robust_range(img)


#: a warm-started TV-L1 solve is redone (full pyramid from the same initial flow, then cold)
#: when its mean data residual exceeds FALLBACK_MEAN × the neighbouring frame's + 0.05, or its
#: 99th percentile exceeds FALLBACK_P99 × the neighbour's + 0.5 (0–255 units): a localised
#: failure (a region locked onto a wrong minimum) shows up in the tail of the residual. On
#: real recordings the residual also grows naturally at the onset of a twitch (appearance
#: changes), by up to ~1.4× (mean) and ~1.9× (tail) per frame, so an occasional frame is
#: re-solved needlessly; if the full-pyramid solve finds no lower residual the warm result
#: is kept without trying a cold start.
FALLBACK_MEAN = 1.4
FALLBACK_P99 = 2.0


def _solve(I0, I1, p, init, vr, prev_res, t, record):
    """One pair. A warm-started TV-L1 solve whose data residual jumps (a change from the
    neighbouring frame too large for the finest levels) is redone with the full pyramid from
    the same initial flow, then from a cold start; the lowest residual wins.
    ``prev_res`` / return value: (mean, p99) residual of the neighbouring / this frame."""
    st = {}
    flow = compute_flow(I0, I1, p, init=init, value_range=vr, info=st)
    if "residual" not in st:
        return flow, None
    res = (st["residual"], st["residual_p99"])
    its = st["iterations"]

    def bad(r):
        return r[0] > FALLBACK_MEAN * prev_res[0] + 0.05 or r[1] > FALLBACK_P99 * prev_res[1] + 0.5

    if init is not None and prev_res is not None and bad(res):
        record.setdefault("restarts", []).append(int(t))
        for how in ("full_pyramid", "cold"):
            st2 = {}
            f2 = tvl1_flow(I0, I1, p.tvl1, init=init if how == "full_pyramid" else None, value_range=vr,
                           info=st2, full_pyramid=True)
            its += st2["iterations"]
            r2 = (st2["residual"], st2["residual_p99"])
            if how == "full_pyramid" and r2[1] > 0.98 * res[1]:
                break  # no better minimum from the full pyramid: the warm start was right
            if r2[1] < res[1]:
                flow, res = f2, r2
            if not bad(res):
                break
    record["iterations"][t] = int(its)
    record.setdefault("residuals", {})[t] = float(res[0])
    return flow, res


def _coarse_shape(box, factor: int) -> tuple[int, int]:
    h, w = box[1] - box[0], box[3] - box[2]
    return max(4, int(round(h / factor))), max(4, int(round(w / factor)))


def _load(frames, t, box, factor):
    """Frame t on the bbox, block-averaged by ``factor`` (the grid the flow is solved on)."""
    a = read_frame(frames, t, box, check_finite=True)
    if factor == 1:
        return a
    ch, cw = _coarse_shape(box, factor)
    return np.ascontiguousarray(cv2.resize(a, (cw, ch), interpolation=cv2.INTER_AREA))


def _full(flow, box, factor):
    """A flow solved on the coarse grid, interpolated back to the bbox grid (px of the bbox)."""
    if factor == 1:
        return flow
    from .tvl1 import resize_flow

    return resize_flow(flow, (box[1] - box[0], box[3] - box[2]))


def _iter_reference(frames, T, box, ref, p, progress, record):
    record["reference_frame"] = ref
    f = record["downsample"]
    I0 = _load(frames, ref, box, f)
    vr = _value_range(I0, p)
    record["value_range"] = vr
    done = 0
    flow0 = np.zeros((box[1] - box[0], box[3] - box[2], 2), np.float32)
    done += 1
    if progress is not None:
        progress(done, T)
    yield ref, flow0
    for side in (range(ref + 1, T), range(ref - 1, -1, -1)):
        prev = None
        prev_res = None
        for t in side:
            flow, prev_res = _solve(I0, _load(frames, t, box, f), p, prev, vr, prev_res, t, record)
            done += 1
            if progress is not None:
                progress(done, T)
            yield t, _full(flow, box, f)
            prev = flow if record["warm_start"] else None


def _iter_frame_to_frame(frames, T, box, p, progress, record):
    f = record["downsample"]
    prev_img = _load(frames, 0, box, f)
    vr = _value_range(prev_img, p)
    record["value_range"] = vr
    prev = None
    prev_res = None
    for t in range(1, T):
        img = _load(frames, t, box, f)
        flow, prev_res = _solve(prev_img, img, p, prev, vr, prev_res, t, record)
        if progress is not None:
            progress(t, T - 1)
        yield t, _full(flow, box, f)
        prev, prev_img = (flow if record["warm_start"] else None), img


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open (start, stop) runs of True in a 1-D boolean array."""
    runs = []
    t = 0
    n = len(mask)
    while t < n:
        if mask[t]:
            s = t
            while t < n and mask[t]:
                t += 1
            runs.append((s, t))
        else:
            t += 1
    return runs


def motion_signal(frames, bbox=None, max_pixels: int = 16384) -> tuple[np.ndarray, np.ndarray, int]:
    """Cheap motion signal of a recording.

    Frames are cropped to ``bbox``, block-averaged (``cv2.INTER_AREA``) by an integer factor so
    that at most ``max_pixels`` remain, and their own mean is subtracted (insensitive to global
    flicker). Returns ``(m, stack, factor)``: m[t] = mean |S_t − S_{t−1}| (intensity units,
    m[0] = m[1]) and the small stack S (T, h, w) float32.
    """
    frames, shape = as_frames(frames)
    box = check_bbox(bbox, shape[1:])
    h, w = box[1] - box[0], box[3] - box[2]
    f = max(1, int(math.ceil(math.sqrt(h * w / max_pixels))))
    sh, sw = max(1, h // f), max(1, w // f)
    T = shape[0]
    stack = np.empty((T, sh, sw), np.float32)
    for t in range(T):
        a = read_frame(frames, t, box, check_finite=True)
        s = cv2.resize(a, (sw, sh), interpolation=cv2.INTER_AREA) if f > 1 else a
        stack[t] = s - s.mean()
    m = np.zeros(T)
    if T > 1:
        m[1:] = np.abs(np.diff(stack, axis=0)).mean(axis=(1, 2))
        m[0] = m[1]
    return m, stack, f


def choose_reference_frame(frames, bbox=None, *, quiet_fraction: float = 0.25, min_run: int = 3,
                           max_pixels: int = 16384, warn: bool = True) -> tuple[int, dict]:
    """Pick a frame at rest: the quietest point of the longest quiet (diastolic) stretch.

    Method: the motion signal m(t) (:func:`motion_signal`, mean absolute frame-to-frame
    intensity change on a downsampled bbox) is smoothed by a 3-frame running median. Frames
    with m below ``low + quiet_fraction·(high − low)`` (low, high = 10th and 90th percentiles)
    are quiet; runs of ≥ ``min_run`` quiet frames are candidate diastolic intervals (shorter runs
    are turning points such as the peak of a contraction). The longest run (ties: the quieter)
    wins; within it, the frame with the smallest motion (ties: nearest to the run centre) is
    the reference. A second signal, the deviation d(t) = mean |S_t − S_ref| from the chosen
    frame, tells whether frame 0 is displaced from rest.

    Returns
    -------
    (index, info) with info keys: ``motion`` (T,), ``deviation`` (T,), ``threshold``,
    ``intervals`` [(start, stop)], ``interval``, ``starts_at_rest``, ``downsample``,
    ``active`` (False when no beats were detected: every frame is quiet).

    Warns
    -----
    RestFrameWarning
        when frame 0 is moving or its deviation from the rest frame is well above that of
        the quiet frames (the recording starts mid-contraction). Pass the reference frame
        explicitly (``FlowParams.reference_frame``) to silence it.
    """
    if not 0 < quiet_fraction < 1:
        raise InputError(f"quiet_fraction must be in (0, 1), got {quiet_fraction!r}.")
    m, stack, factor = motion_signal(frames, bbox, max_pixels)
    T = len(m)
    if T == 1:
        return 0, dict(motion=m.tolist(), deviation=[0.0], threshold=0.0, intervals=[(0, 1)], interval=(0, 1),
                       starts_at_rest=True, downsample=factor, active=False)
    ms = m.copy()
    if T >= 3:
        padded = np.concatenate([m[:1], m, m[-1:]])
        ms = np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)
    low, high = np.percentile(ms, [10, 90])
    noise = float(np.median(ms))
    active = (high - low) > 0.5 * max(low, 1e-12)   # beats lift the motion well above its floor
    thr = float(low + quiet_fraction * (high - low)) if active else float(ms.max())
    quiet = ms <= thr
    runs = [r for r in _runs(quiet) if r[1] - r[0] >= min(min_run, T)] or _runs(quiet)
    best = max(runs, key=lambda r: (r[1] - r[0], -float(ms[r[0]:r[1]].mean())))
    s, e = best
    seg = ms[s:e]
    centre = 0.5 * (s + e - 1)
    idx = np.arange(s, e)
    ref = int(idx[np.lexsort((np.abs(idx - centre), seg))][0])
    dev = np.abs(stack - stack[ref]).mean(axis=(1, 2))
    quiet_dev = dev[quiet]
    d_low = float(np.percentile(quiet_dev, 50)) if quiet_dev.size else 0.0
    d_high = float(np.percentile(dev, 95))
    starts_at_rest = True
    if active:
        moving0 = ms[0] > thr or m[1] > thr
        displaced0 = dev[0] > d_low + quiet_fraction * (d_high - d_low) and d_high > 2 * max(d_low, 1e-12)
        starts_at_rest = not (moving0 or displaced0)
    info = dict(motion=m.tolist(), deviation=dev.tolist(), threshold=thr, intervals=[tuple(map(int, r)) for r in runs],
                interval=(int(s), int(e)), starts_at_rest=bool(starts_at_rest), downsample=int(factor),
                active=bool(active), noise_level=noise)
    if warn and not starts_at_rest:
        warnings.warn(RestFrameWarning(
            f"The recording does not start at rest (frame 0 is {'moving' if ms[0] > thr else 'displaced'}; "
            f"quiet level {low:.3g}, frame-0 motion {m[1]:.3g}). Using frame {ref} (quietest point of the "
            f"diastolic interval {s}–{e - 1}) as the reference; set FlowParams.reference_frame to override.",
            param="reference_frame"), stacklevel=2)
    return ref, info
