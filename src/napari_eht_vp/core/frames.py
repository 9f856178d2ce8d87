"""Frame access: read a recording one frame at a time, cropped before anything else is done.

Every stage takes ``frames``: any (T, Y, X) array-like that can be indexed by frame
(``frames[t]``) — a numpy array, a memory map, a dask array, :class:`~.video.LazyFrames`, or a
:class:`~.video.Video` (its ``.data`` is used). Only the requested frame (and, with a bbox, only
its crop) is converted to float, so a recording is never held in memory as a whole. Frames of
a read-only memory map (uncompressed TIFF) are released from the process's resident memory once
copied out (``madvise(MADV_DONTNEED)``; the pages stay in the system's file cache), so a pass over
a long recording does not keep the whole file resident.
"""

from __future__ import annotations

import mmap

import numpy as np

from .errors import InputError

__all__ = ["as_frames", "n_frames", "frame_shape", "read_frame", "sample_frames", "release_pages"]


def as_frames(frames):
    """``(frames, (T, Y, X))``: the underlying (T, Y, X) array-like (unwraps :class:`Video`-like
    objects with ``.data`` and ``.n_frames``) and its shape.

    Raises :class:`InputError` when the frames are not 3-D or there are none.
    """
    if hasattr(frames, "data") and hasattr(frames, "n_frames") and not isinstance(frames, np.ndarray):
        frames = frames.data
    shape = getattr(frames, "shape", None)
    if shape is None:
        frames = np.asarray(frames)
        shape = frames.shape
    if len(shape) != 3:
        raise InputError(f"Expected frames of shape (T, Y, X), got shape {tuple(shape)}; pick one channel "
                         "and one z-plane when reading the video.", param="video")
    if shape[0] < 1:
        raise InputError("The recording has no frames.", param="video")
    return frames, tuple(int(s) for s in shape)


def n_frames(frames) -> int:
    """Number of frames T of a (T, Y, X) array-like (or a sequence of frames)."""
    if hasattr(frames, "data") and hasattr(frames, "n_frames") and not isinstance(frames, np.ndarray):
        return int(frames.n_frames)
    return int(frames.shape[0]) if hasattr(frames, "shape") else len(frames)


def frame_shape(frames) -> tuple[int, int]:
    """(Y, X) of the frames of a (T, Y, X) array-like (or a sequence of frames)."""
    if hasattr(frames, "data") and hasattr(frames, "n_frames") and not isinstance(frames, np.ndarray):
        frames = frames.data
    if hasattr(frames, "shape") and len(frames.shape) == 3:
        return int(frames.shape[1]), int(frames.shape[2])
    return tuple(int(s) for s in np.asarray(frames[0]).shape[:2])


def read_frame(frames, t: int, bbox=None, *, dtype=np.float32, step: int = 1,
               check_finite: bool = False) -> np.ndarray:
    """Frame ``t`` (cropped to the half-open ``bbox`` = (y0, y1, x0, x1) px if given) as a
    C-contiguous array of ``dtype`` (None: the recording's own type).

    ``step``: keep every ``step``-th pixel along y and x of the crop (statistics on a subsample).
    ``check_finite``: raise :class:`InputError` naming the frame when it holds NaN/inf.
    """
    full = f = frames[int(t)]
    if bbox is not None or step != 1:
        y0, y1, x0, x1 = bbox if bbox is not None else (None, None, None, None)
        f = f[y0:y1:step, x0:x1:step]
    a = np.ascontiguousarray(np.asarray(f, dtype=dtype))
    if isinstance(full, np.memmap):
        release_pages(full)
    if check_finite and not np.isfinite(a).all():
        raise InputError(f"Frame {int(t)} contains NaN or infinite values; optical flow needs finite intensities.",
                         param="video")
    return a


_DONTNEED = getattr(mmap, "MADV_DONTNEED", None)


def release_pages(view) -> bool:
    """Drop the pages under ``view`` (a slice of a read-only :class:`numpy.memmap`) from this
    process's resident memory (they stay in the system's file cache: reading them again costs a
    minor page fault). Does nothing (False) for other arrays, writable or copy-on-write maps, or
    where ``madvise`` is not available."""
    if _DONTNEED is None or not isinstance(view, np.memmap) or getattr(view, "mode", None) != "r":
        return False
    mm = getattr(view, "_mmap", None)
    if not isinstance(mm, mmap.mmap) or view.nbytes == 0:
        return False
    if any(s < 0 for s in view.strides):
        return False
    # bytes spanned by the view (a strided view, e.g. one channel, spans the others' bytes too)
    span = sum((n - 1) * s for n, s in zip(view.shape, view.strides)) + view.itemsize
    try:
        base = np.frombuffer(mm, np.uint8, count=1).ctypes.data
        start = view.ctypes.data - base  # first byte of the view in the map
        s0 = start - start % mmap.PAGESIZE
        length = min(start + span, len(mm)) - s0
        if s0 < 0 or length <= 0:
            return False
        mm.madvise(_DONTNEED, s0, length)
    except (ValueError, OSError, BufferError, TypeError):
        return False
    return True


def sample_frames(frames, max_frames: int, bbox=None, dtype=np.float32) -> np.ndarray:
    """Stack (K, h, w) of up to ``max_frames`` evenly spaced frames (first and last included)."""
    T = n_frames(frames)
    if T < 1:
        raise InputError("The video has no frames.", param="video")
    idx = np.unique(np.linspace(0, T - 1, min(T, int(max_frames))).round().astype(int))
    return np.stack([read_frame(frames, int(i), bbox, dtype=dtype) for i in idx])
