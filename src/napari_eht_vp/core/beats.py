"""Beat detection and twitch metrics of a contraction trace (force or displacement).

Definitions (all times in s; crossing times are linearly interpolated between frames, the
peak by a parabola through the three samples around the maximum):

* **baseline**: the diastolic level, a piecewise-linear curve through one point per quiet diastolic stretch: the median time and median
  value of the samples outside every beat (one frame before its onset to its RT90 crossing
  + RT90/2) and below 5 % of the amplitude; extrapolated linearly from the two nearest points
  before the first and after the last stretch. It removes slow drift. (A first estimate, used to
  find the beats, goes through the mean of the lowest 20 % of each inter-beat interval.)
  The *amplitude* A of a beat is its peak minus the baseline at the peak.
* **onset**: the last time before the peak at which the baseline-corrected signal rises
  through ``max(onset_fraction · A, 3 σ)``, σ = noise level (robust std of the diastolic
  samples' first differences / √2). With the default ``onset_fraction = 0.002`` this is the
  departure from the baseline.
* **time to peak** (``time_to_peak_s``): onset → peak.
* **RT50 / RT90** (``rt50_s`` / ``rt90_s``): from the *peak* to the first time after it at
  which the corrected signal has fallen to 50 % / 10 % of A (i.e. 50 % / 90 % relaxed).
* **FWHM** (``fwhm_s``): time between the 50 % crossings on the upstroke and the decay.
* **rise_10_90_s**: time from the 10 % to the 90 % crossing on the upstroke.
* **max contraction / relaxation velocity**: the maximum and (minus) the minimum of the
  time derivative (central differences, units/s) between onset and peak, and between the
  peak and the RT90 crossing.
* **rate_hz**: per beat, 1 / (time since the previous peak); overall, (n − 1) / (t_last − t_first)
  over the detected peaks.

A beat is *complete* when its onset and its RT90 crossing lie inside the recording; means are
over complete beats only. A :class:`BeatWarning` is issued when fewer than two complete beats
are found. Peaks are found with ``scipy.signal.find_peaks`` on the drift-corrected signal with a
prominence threshold (default: 30 % of the robust range) and a minimum distance.
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings

import numpy as np

from .errors import InputError
from .params import Params
from .tracks import atomic_write_text

__all__ = ["BeatParams", "BeatResult", "BeatWarning", "detect_beats", "BEAT_COLUMNS"]

BEAT_COLUMNS = (
    "beat", "signal", "complete", "onset_s", "peak_s", "peak_value", "amplitude", "rate_hz",
    "time_to_peak_s", "rt50_s", "rt90_s", "fwhm_s", "rise_10_90_s",
    "max_contraction_velocity", "max_relaxation_velocity",
)
_METRICS = ("peak_value", "amplitude", "rate_hz", "time_to_peak_s", "rt50_s", "rt90_s", "fwhm_s", "rise_10_90_s",
            "max_contraction_velocity", "max_relaxation_velocity")


class BeatWarning(UserWarning):
    """Fewer than two complete beats: rate and mean metrics are unreliable."""


@dataclasses.dataclass
class BeatParams(Params):
    """Beat detection settings.

    prominence : minimum peak prominence in signal units (None: ``prominence_fraction`` of the
        robust range, 99th − 1st percentile, of the drift-corrected signal).
    prominence_fraction : see above (default 0.3).
    min_interval_s : minimum time between beats (s); default 0.25 s (240 beats/min).
    onset_fraction : onset threshold as a fraction of the amplitude (see module docstring).
    detrend : remove slow drift with the diastolic baseline (True) or use the global 5th
        percentile as a constant baseline (False).
    """

    prominence: float | None = None
    prominence_fraction: float = 0.3
    min_interval_s: float = 0.25
    onset_fraction: float = 0.002
    detrend: bool = True


@dataclasses.dataclass
class BeatResult:
    """Detected beats of one signal.

    beats : list of per-beat dicts (keys :data:`BEAT_COLUMNS`).
    mean : dict of metric → mean over complete beats (NaN if none).
    rate_hz : overall beat rate from the peak times (NaN with fewer than two peaks).
    baseline : (T,) baseline used; peaks : (K,) frame indices of the peaks.
    signal_name, unit.
    """

    beats: list
    mean: dict
    rate_hz: float
    baseline: np.ndarray
    peaks: np.ndarray
    signal_name: str = "signal"
    unit: str = ""
    fps: float = 1.0

    @property
    def n_beats(self) -> int:
        return len(self.beats)

    @property
    def n_complete(self) -> int:
        return int(sum(bool(b["complete"]) for b in self.beats))

    def table(self) -> dict[str, list]:
        return {c: [b[c] for b in self.beats] for c in BEAT_COLUMNS}

    def to_dict(self) -> dict:
        clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v  # noqa: E731
        return {
            "signal": self.signal_name, "unit": self.unit, "n_beats": self.n_beats,
            "n_complete": self.n_complete, "rate_hz": clean(float(self.rate_hz)),
            "mean": {k: clean(float(v)) for k, v in self.mean.items()},
            "beats": [{k: (clean(v) if isinstance(v, float) else v) for k, v in b.items()} for b in self.beats],
        }


def beats_to_csv(path, results) -> None:
    """Write one or more :class:`BeatResult` to ``beats.csv`` (one row per beat)."""
    buf = io.StringIO()
    buf.write(",".join(BEAT_COLUMNS) + "\n")
    for res in results:
        for b in res.beats:
            row = []
            for c in BEAT_COLUMNS:
                v = b[c]
                if isinstance(v, bool):
                    row.append("1" if v else "0")
                elif isinstance(v, float):
                    row.append("" if not math.isfinite(v) else f"{v:.6g}")
                else:
                    row.append(str(v))
            buf.write(",".join(row) + "\n")
    atomic_write_text(path, buf.getvalue())


def _cross(t, y, i0, i1, level, rising: bool = True):
    """Time at which ``y`` falls to ``level`` scanning from the peak ``i0`` towards ``i1``
    (backwards for the upstroke, forwards for the decay), linearly interpolated; NaN if
    it never does inside [i0, i1]."""
    step = 1 if i1 >= i0 else -1
    for k in range(i0 + step, i1 + step, step):
        if y[k] <= level:
            kp = k - step
            if y[kp] == y[k]:
                return float(t[k])
            return float(t[k] + (level - y[k]) / (y[kp] - y[k]) * (t[kp] - t[k]))
    return float("nan")


def _baseline(x, peaks, fps, detrend):
    T = x.size
    if not detrend or len(peaks) < 2:
        return np.full(T, np.percentile(x, 5))
    bounds = [0] + list(peaks) + [T - 1]
    tt, vv = [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = x[a:b + 1]
        if seg.size < 3:
            continue
        k = max(1, int(round(0.2 * seg.size)))
        idx = np.argsort(seg)[:k]
        tt.append(a + idx.mean())
        vv.append(seg[idx].mean())
    if not tt:
        return np.full(T, np.percentile(x, 5))
    return np.interp(np.arange(T), tt, vv)


def _quiet_baseline(x, y, t, beats, fps):
    """Baseline through the quiet diastolic stretches: samples outside every beat (from one
    frame before its onset to its RT90 crossing + half its RT90) and below 5 % of the
    amplitude; one point (median time, median value) per stretch of ≥ 3 samples."""
    T = x.size
    busy = np.zeros(T, bool)
    amps = [b["amplitude"] for b in beats if math.isfinite(b["amplitude"])]
    if not amps:
        return None
    amp = float(np.median(amps))
    for b in beats:
        on = b["onset_s"] if math.isfinite(b["onset_s"]) else 0.0
        end = b["peak_s"] + 1.5 * b["rt90_s"] if math.isfinite(b["rt90_s"]) else t[-1] + 1.0
        busy[(t >= on - 1.0 / fps) & (t <= end)] = True
    quiet = ~busy & (y < 0.05 * amp)
    pts_t, pts_v = [], []
    idx = np.flatnonzero(quiet)
    if idx.size == 0:
        return None
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for run in np.split(idx, breaks + 1):
        if run.size >= 3:
            pts_t.append(float(np.median(t[run])))
            pts_v.append(float(np.median(x[run])))
    if not pts_t:
        return None
    base = np.interp(t, pts_t, pts_v)
    if len(pts_t) >= 2:  # linear extrapolation beyond the first/last quiet stretch (drift)
        lo, hi = t < pts_t[0], t > pts_t[-1]
        s0 = (pts_v[1] - pts_v[0]) / (pts_t[1] - pts_t[0])
        s1 = (pts_v[-1] - pts_v[-2]) / (pts_t[-1] - pts_t[-2])
        base[lo] = pts_v[0] + s0 * (t[lo] - pts_t[0])
        base[hi] = pts_v[-1] + s1 * (t[hi] - pts_t[-1])
    return base


def detect_beats(signal, fps: float, params: BeatParams | None = None, *, name: str = "signal",
                 unit: str = "", warn: bool = True) -> BeatResult:
    """Detect beats in ``signal`` (T,) sampled at ``fps`` (frames/s) and measure twitch metrics.

    The signal must rise on contraction (force, or the magnitude of shortening). Units of the
    amplitude and velocities are those of the signal (velocities per second).
    """
    p = params or BeatParams()
    x = np.asarray(signal, float).ravel()
    if not fps or fps <= 0:
        raise InputError("Beat detection needs the frame rate; pass --fps (frames/s).")
    if x.size < 5:
        raise InputError(f"Beat detection needs at least 5 samples, got {x.size}.")
    if not np.all(np.isfinite(x)):
        good = np.isfinite(x)
        if good.sum() < 5:
            raise InputError("Beat detection: the signal is (almost) all NaN.")
        x = np.interp(np.arange(x.size), np.flatnonzero(good), x[good])
    from scipy.signal import find_peaks

    T = x.size
    t = np.arange(T) / float(fps)
    dist = max(1, int(round(p.min_interval_s * fps)))

    def find(y):
        lo, hi = np.percentile(y, [1, 99])
        prom = p.prominence if p.prominence is not None else p.prominence_fraction * (hi - lo)
        if prom <= 0:
            return np.array([], int)
        pk, _ = find_peaks(y, prominence=prom, distance=dist)
        return pk

    peaks = find(x - np.percentile(x, 5))
    base = _baseline(x, peaks, fps, p.detrend)
    y = x - base
    peaks = find(y)
    base = _baseline(x, peaks, fps, p.detrend)
    y = x - base

    def measure(base):
        y = x - base
        # noise: robust std of differences in the diastolic part
        amp_all = np.percentile(y, 99) - np.percentile(y, 1)
        dia = y < 0.1 * amp_all
        dd = np.diff(y[dia]) if dia.sum() > 3 else np.diff(y)
        sigma = 1.4826 * np.median(np.abs(dd - np.median(dd))) / np.sqrt(2) if dd.size else 0.0
        vel = np.gradient(x, 1.0 / fps)

        beats = []
        prev_peak_t = None
        for k, i in enumerate(peaks):
            # parabolic sub-frame peak
            if 0 < i < T - 1:
                a, b, c = y[i - 1], y[i], y[i + 1]
                den = a - 2 * b + c
                off = 0.5 * (a - c) / den if den != 0 else 0.0
                off = float(np.clip(off, -0.5, 0.5))
                amp = b - 0.25 * (a - c) * off
            else:
                off, amp = 0.0, y[i]
            tp = t[i] + off / fps
            peak_value = float(x[i] if off == 0 else amp + base[i])
            lo = peaks[k - 1] if k > 0 else 0
            hi = peaks[k + 1] if k + 1 < len(peaks) else T - 1
            thr = max(p.onset_fraction * amp, 3.0 * sigma)
            onset = _cross(t, y, i, lo, thr, rising=True) if i > lo else float("nan")
            t50u = _cross(t, y, i, lo, 0.5 * amp, rising=True)
            t10u = _cross(t, y, i, lo, 0.1 * amp, rising=True)
            t90u = _cross(t, y, i, lo, 0.9 * amp, rising=True)
            t50d = _cross(t, y, i, hi, 0.5 * amp, rising=False)
            t10d = _cross(t, y, i, hi, 0.1 * amp, rising=False)
            i_on = int(np.floor(onset * fps)) if math.isfinite(onset) else lo
            i_90 = int(np.ceil(t10d * fps)) if math.isfinite(t10d) else hi
            vmax = float(np.max(vel[max(i_on, 0):i + 1])) if i >= i_on else float("nan")
            vmin = float(-np.min(vel[i:min(i_90, T - 1) + 1]))
            rate = 1.0 / (tp - prev_peak_t) if prev_peak_t is not None else float("nan")
            prev_peak_t = tp
            beats.append({
                "beat": k, "signal": name, "complete": bool(math.isfinite(onset) and math.isfinite(t10d)),
                "onset_s": onset, "peak_s": float(tp), "peak_value": peak_value, "amplitude": float(amp),
                "rate_hz": float(rate), "time_to_peak_s": float(tp - onset), "rt50_s": float(t50d - tp),
                "rt90_s": float(t10d - tp), "fwhm_s": float(t50d - t50u), "rise_10_90_s": float(t90u - t10u),
                "max_contraction_velocity": vmax, "max_relaxation_velocity": vmin,
            })
        return beats, y

    beats, y = measure(base)
    if p.detrend and len(beats) >= 1:
        base2 = _quiet_baseline(x, y, t, beats, fps)
        if base2 is not None:
            base = base2
            beats, y = measure(base)

    complete = [b for b in beats if b["complete"]]
    mean = {}
    for m in _METRICS:
        vals = np.array([b[m] for b in complete], float)
        vals = vals[np.isfinite(vals)]
        mean[m] = float(vals.mean()) if vals.size else float("nan")
    pt = np.array([b["peak_s"] for b in beats])
    rate = float((len(pt) - 1) / (pt[-1] - pt[0])) if len(pt) >= 2 and pt[-1] > pt[0] else float("nan")
    mean["rate_hz"] = rate
    if warn and len(complete) < 2:
        warnings.warn(f"Only {len(complete)} complete beat(s) found in {name}; beat rate and mean twitch "
                      "metrics are unreliable (record longer).", BeatWarning, stacklevel=2)
    return BeatResult(beats=beats, mean=mean, rate_hz=rate, baseline=base, peaks=np.asarray(peaks, int),
                      signal_name=name, unit=unit, fps=float(fps))
