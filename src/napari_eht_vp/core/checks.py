"""Plausibility checks of the data: bad frames, motion within noise, doubtful particles.

Numbers are only reported with the confidence the data support. Three checks run in
``run_track`` (:mod:`core.pipeline`) and their findings go into ``summary.json``
(``frames``, ``motion``, ``warnings``) where the CLI and the GUI read them:

* :func:`check_frames` — per-frame statistics on a downsampled frame: *blank* frames (no
  contrast: black, white or uniform; ``std < 10 %`` of the median frame's), *flash* frames
  (mean brightness off the median by more than 10 % and more than 5 robust σ of the
  frame-to-frame brightness) and *duplicated* frames (identical to the previous one: a
  dropped frame re-sent by the camera; only when fewer than a fifth of the frames are). Bad
  frames are replaced by their nearest good neighbour for tracking (:class:`CleanFrames`),
  never used as the reference, and their tracked values are interpolated in time
  (:func:`interpolate_bad`). A recording whose frames all lack contrast is refused.
* :func:`noise_sigma` and :func:`gate_beats` — a beat counts only when its amplitude is at
  least :data:`MIN_BEAT_SNR` × the signal's noise (robust σ of the second differences,
  floored at the trackers' resolution :data:`MOTION_FLOOR_PX`); a signal whose beats all fail
  has "no beats" (not a tiny beat). :func:`motion_summary` states whether the motion is
  within noise; :func:`require_motion` refuses to fit such a run.
* :func:`doubtful_warning` — most particles below the quality threshold.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np

from .errors import DataWarning, InputError
from .frames import as_frames, read_frame

__all__ = [
    "FrameCheck", "check_frames", "CleanFrames", "interpolate_bad", "noise_sigma", "gate_beats",
    "motion_summary", "require_motion", "doubtful_warning", "plausible_metadata", "DataWarning",
    "MIN_BEAT_SNR", "MOTION_FLOOR_PX", "DOUBTFUL_MAJORITY",
]

#: a beat's amplitude must be at least this many noise σ
MIN_BEAT_SNR = 6.0
#: displacements below this (px) are not resolved by the trackers (their precision on
#: noise-free synthetic frames is ~0.005 px, docs/tracking.md): the noise floor of every signal
MOTION_FLOOR_PX = 0.005
#: warn when more than this fraction of the particles is doubtful
DOUBTFUL_MAJORITY = 0.5
#: plausible ranges (warn outside): frames/s and µm/px of EHT / microtissue recordings
FPS_RANGE = (2.0, 5000.0)
PIXEL_SIZE_RANGE_UM = (0.02, 50.0)


# -- frames ---------------------------------------------------------------------------------------

@dataclasses.dataclass
class FrameCheck:
    """Per-frame findings of :func:`check_frames`.

    bad : (T,) bool. reasons : {frame: "blank" | "flash" | "duplicate"}. mean, std : (T,)
    brightness and contrast of each (downsampled) frame.
    """

    bad: np.ndarray
    reasons: dict
    mean: np.ndarray
    std: np.ndarray

    @property
    def n_bad(self) -> int:
        return int(self.bad.sum())

    @property
    def good(self) -> np.ndarray:
        return np.flatnonzero(~self.bad)

    def nearest_good(self, i: int) -> int:
        """The good frame nearest to ``i`` (the earlier one on ties)."""
        g = self.good
        return int(g[np.argmin(np.abs(g - int(i)) + 1e-3 * (g > i))])

    def to_dict(self) -> dict:
        return {"n_bad": self.n_bad, "bad": {str(k): v for k, v in sorted(self.reasons.items())},
                "interpolated": self.n_bad > 0}

    def message(self) -> str | None:
        if not self.n_bad:
            return None
        by: dict = {}
        for f, why in sorted(self.reasons.items()):
            by.setdefault(why, []).append(f)
        parts = [f"{why} frame(s) {_ranges(fs)}" for why, fs in by.items()]
        return (f"{self.n_bad} bad frame(s): {'; '.join(parts)}. They were not used as the reference; their "
                "tracks and force are interpolated from the neighbouring frames.")


def _ranges(frames: list) -> str:
    out, start, prev = [], None, None
    for f in frames:
        if start is None:
            start = prev = f
        elif f == prev + 1:
            prev = f
        else:
            out.append(f"{start}" if start == prev else f"{start}–{prev}")
            start = prev = f
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}–{prev}")
    return ", ".join(out[:8]) + (" …" if len(out) > 8 else "")


def check_frames(frames, bbox=None, max_pixels: int = 16384) -> FrameCheck:
    """Find blank, flash and duplicated frames (see the module docstring); streams the frames.

    ``bbox`` (y0, y1, x0, x1) px restricts the statistics (default: the whole frame).
    Raises :class:`InputError` when no frame has contrast.
    """
    frames, (T, Y, X) = as_frames(frames)
    y0, y1, x0, x1 = bbox if bbox is not None else (0, Y, 0, X)
    step = max(1, int(math.ceil(math.sqrt((y1 - y0) * (x1 - x0) / max_pixels))))
    mean, std, diff = np.zeros(T), np.zeros(T), np.full(T, np.inf)
    prev = None
    for t in range(T):
        a = read_frame(frames, t, (y0, y1, x0, x1), dtype=np.float64, step=step)
        mean[t], std[t] = float(a.mean()), float(a.std())
        if prev is not None:
            diff[t] = float(np.abs(a - prev).mean())
        prev = a
    if not np.any(std > 0):
        raise InputError("Every frame of the recording is uniform (no contrast, e.g. all zero) in the analysed region; "
                         "there is nothing to track. Check the file and the ROI.")
    reasons: dict[int, str] = {}
    med_std = float(np.median(std))
    for t in np.flatnonzero(std < 0.1 * med_std):
        reasons[int(t)] = "blank"
    level = float(np.median(mean))
    jumps = np.abs(np.diff(mean))
    sig = 1.4826 * float(np.median(jumps)) / math.sqrt(2) if jumps.size else 0.0
    dev = np.abs(mean - level)
    for t in np.flatnonzero((dev > 0.10 * abs(level)) & (dev > 5 * sig)):
        reasons.setdefault(int(t), "flash")
    dup = np.flatnonzero(diff <= 1e-9 * max(abs(level), 1.0))
    if 0 < dup.size < 0.2 * T:
        for t in dup:
            reasons.setdefault(int(t), "duplicate")
    bad = np.zeros(T, bool)
    bad[list(reasons)] = True
    if (~bad).sum() < 2:
        raise InputError(f"Only {int((~bad).sum())} of the {T} frames are usable ({_ranges(sorted(reasons))} are "
                         "blank, flashed or duplicated); tracking needs at least 2.")
    return FrameCheck(bad=bad, reasons=reasons, mean=mean, std=std)


class CleanFrames:
    """A (T, Y, X) array-like that shows each bad frame as its nearest good frame (so no
    tracker and no reference choice ever sees a blank or flashed frame)."""

    def __init__(self, frames, check: FrameCheck):
        self._frames = frames
        self._map = np.arange(int(frames.shape[0]))
        for t in np.flatnonzero(check.bad):
            self._map[t] = check.nearest_good(int(t))
        self.shape = tuple(frames.shape)
        self.dtype = frames.dtype
        self.ndim = len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        if not isinstance(key, tuple):
            key = (key,)
        first, rest = key[0], key[1:]
        if isinstance(first, (int, np.integer)):
            return self._frames[(int(self._map[int(first)]), *rest)]
        idx = self._map[first]
        return np.stack([np.asarray(self._frames[(int(i), *rest)]) for i in np.atleast_1d(idx)])

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out.astype(dtype) if dtype is not None else out


def interpolate_bad(values: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """``values`` (T, ...) with the rows of bad frames linearly interpolated in time between
    the nearest good frames (held at the ends)."""
    v = np.array(values, float, copy=True)
    bad = np.asarray(bad, bool)
    if not bad.any():
        return v
    good = np.flatnonzero(~bad)
    t = np.arange(v.shape[0])
    flat = v.reshape(v.shape[0], -1)
    for k in range(flat.shape[1]):
        flat[bad, k] = np.interp(t[bad], good, flat[good, k])
    return flat.reshape(v.shape)


# -- signals and beats ---------------------------------------------------------------------------

def noise_sigma(signal, floor: float = 0.0) -> float:
    """Robust noise σ of a time series: 1.4826 · MAD of its second differences / √6 (a smooth
    twitch has small second differences except at its turning points), at least ``floor``."""
    x = np.asarray(signal, float)
    x = x[np.isfinite(x)]
    if x.size < 4:
        return float(floor)
    d2 = np.diff(x, 2)
    s = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)
    return float(max(s, floor))


def gate_beats(result, sigma: float, min_snr: float = MIN_BEAT_SNR):
    """The :class:`core.beats.BeatResult` without the beats whose amplitude is below
    ``min_snr`` × ``sigma`` (means and rate recomputed from the kept beats); returns
    (result, n_dropped)."""
    idx = [i for i, b in enumerate(result.beats) if _finite(b.get("amplitude")) and b["amplitude"] >= min_snr * sigma]
    dropped = len(result.beats) - len(idx)
    if dropped == 0:
        return result, 0
    keep = [dict(result.beats[i], beat=k) for k, i in enumerate(idx)]
    complete = [b for b in keep if b.get("complete")]
    mean = {k: (float(np.mean([b[k] for b in complete if _finite(b.get(k))]))
                if any(_finite(b.get(k)) for b in complete) else float("nan")) for k in result.mean}
    peaks_s = [b["peak_s"] for b in keep if _finite(b.get("peak_s"))]
    rate = (len(peaks_s) - 1) / (peaks_s[-1] - peaks_s[0]) if len(peaks_s) >= 2 and peaks_s[-1] > peaks_s[0] \
        else float("nan")
    peaks = np.asarray(result.peaks)
    if peaks.size == len(result.beats):
        peaks = peaks[idx]
    return dataclasses.replace(result, beats=keep, mean=mean, rate_hz=float(rate), peaks=peaks), dropped


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def motion_summary(signal, sigma: float, unit: str, min_snr: float = MIN_BEAT_SNR) -> dict:
    """{"peak": robust range (99th − 1st percentile), "noise_sigma", "snr", "within_noise", "unit"}."""
    x = np.asarray(signal, float)
    x = x[np.isfinite(x)]
    peak = float(np.percentile(x, 99) - np.percentile(x, 1)) if x.size else 0.0
    snr = peak / sigma if sigma > 0 else float("inf")
    return {"peak": peak, "noise_sigma": float(sigma), "snr": float(snr), "within_noise": bool(snr < min_snr),
            "unit": unit}


def require_motion(run) -> None:
    """Refuse (InputError) to fit a run whose motion is within its noise: from
    ``summary["motion"]`` when ``eht-vp track`` stored it, else from the tracks."""
    s = run.summary or {}
    mot = s.get("motion") if isinstance(s.get("motion"), dict) else None
    if mot is None:
        tr = run.tracks
        d = np.linalg.norm(tr.displacement_um, axis=-1)  # (T, N)
        sig = float(np.median([noise_sigma(d[:, i], MOTION_FLOOR_PX * tr.pixel_size_um) for i in range(d.shape[1])]))
        mot = {"displacement": motion_summary(d.mean(axis=1), sig / math.sqrt(max(d.shape[1], 1)), "um")}
    within = {k: v for k, v in mot.items() if isinstance(v, dict) and v.get("within_noise")}
    if within and len(within) == len([v for v in mot.values() if isinstance(v, dict)]):
        k, v = next(iter(within.items()))
        raise InputError(f"{run.path}: the measured motion is within its noise ({k}: range {v['peak']:.3g} "
                         f"{v['unit']} for a noise σ of {v['noise_sigma']:.3g} {v['unit']}); there is nothing to "
                         "fit. Check the recording (is the tissue beating, in focus, inside the ROI?).")


def doubtful_warning(quality, threshold: float) -> str | None:
    """A warning text when most particles are doubtful (quality below ``threshold``)."""
    q = np.asarray(quality, float)
    n = int((q < threshold).sum())
    if q.size and n > DOUBTFUL_MAJORITY * q.size:
        return (f"{n} of {q.size} virtual particles are doubtful (quality < {threshold:g}): the motion of the tissue "
                "could not be followed reliably (noise-only or out-of-focus recording, wrong ROI, or a reference "
                "frame unlike the others). Do not trust these tracks.")
    return None


def plausible_metadata(fps: float, pixel_size_um: float) -> list[str]:
    """Warning texts for an fps (frames/s) or pixel size (µm/px) outside physical ranges."""
    out = []
    if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        out.append(f"fps = {fps:g} frames/s is outside the usual range {FPS_RANGE[0]:g}–{FPS_RANGE[1]:g} of EHT "
                   "recordings; check the frame rate given (or the file's metadata): every time and velocity "
                   "scales with it.")
    if not PIXEL_SIZE_RANGE_UM[0] <= pixel_size_um <= PIXEL_SIZE_RANGE_UM[1]:
        out.append(f"pixel size = {pixel_size_um:g} µm/px is outside the usual range {PIXEL_SIZE_RANGE_UM[0]:g}–"
                   f"{PIXEL_SIZE_RANGE_UM[1]:g} µm/px; check the pixel size given (or the file's metadata): every "
                   "displacement and force scales with it.")
    return out


def warn(msg: str, store: list | None = None) -> None:
    """Issue a :class:`DataWarning` and append its text to ``store`` (the summary's list)."""
    if store is not None:
        store.append(msg)
    warnings.warn(msg, DataWarning, stacklevel=3)
