"""Beat detection and twitch metrics of a contraction trace (force, deflection or displacement).

The signal rises on contraction. Times are in s; amplitudes in the signal's unit U (µN for
force, µm for displacement); velocities in U/s.

Smoothing and sub-frame timing
------------------------------
The drift-corrected signal is represented by a cubic smoothing spline whose residual is
bounded by the measured noise (``scipy.interpolate.UnivariateSpline`` with ``s = T·σ²``;
an interpolating spline on a noise-free trace). Peaks are the spline's maximum, level
crossings its roots, velocities its derivative. At 30 frames/s this gets the maximum
upstroke velocity of a 130 ms-to-peak twitch within ~1 % where central differences are
27 % low (tests/core/test_beats.py holds the comparison).

Definitions
-----------
* **baseline** (diastolic level): a piecewise-linear curve through one point per quiet
  diastolic stretch: the median time and value of the samples outside every beat (one frame
  before its onset to its RT90 crossing + RT90/2) and below 5 % of the amplitude,
  extrapolated linearly beyond the first and last stretch (removes slow drift). A first
  estimate, used to find the beats, goes through the mean of the lowest 20 % of each
  inter-beat interval. ``detrend=False``: the global 5th percentile.
* **diastolic** value of a beat: the baseline at its onset (the passive level, relative to the
  zero of the signal — for force, relative to the rest frame that defines zero deflection); in
  ``beats.csv`` ``diastolic_force_at_onset_uN`` (``diastolic_<quantity>_at_onset_<unit>``). Not
  the recording's ``lowest_force_between_beats_uN`` of ``summary.json`` (the pillar rest state's
  median of the lowest values between beats, see :mod:`core.pipeline`): the baseline goes
  through the quiet samples only (below 5 % of A), so it misses a level the tissue never relaxes
  below between beats, which that minimum shows (docs/beats.md has the figures).
* **amplitude** A (``active``): peak minus the baseline at the peak; **peak_value**: the peak
  itself (diastolic + active).
* **onset**: the last time before the peak at which the corrected signal rises through
  ``max(onset_fraction · A, 3 σ)`` (σ = noise: robust std of the diastolic samples' first
  differences / √2).
* **time_to_peak_s**: onset → peak. **contraction_time_s**: 10 % → 90 % of A on the upstroke.
* **rt50_s / rt90_s**: peak → the first time after it at which the corrected signal has fallen
  to 50 % / 10 % of A (50 % / 90 % relaxed).
* **duration_50_s / duration_90_s**: between the upstroke and decay crossings of 50 % / 10 %
  of A (duration at 50 % and at 90 % relaxation; ``duration_50_s`` is the FWHM).
* **max_contraction_velocity / max_relaxation_velocity** (U/s): the maximum and minus the
  minimum of the spline's derivative between onset and peak, and between the peak and the
  RT90 crossing.
* **interval_s** (beat-to-beat): peak time minus the previous beat's peak time. The first beat
  has no previous beat: it gets the interval to the next beat and its ``note`` says so (a lone
  beat has no interval). **rate_hz** = 1 / interval_s, **rate_bpm** = 60 · rate_hz.
* **irregular**: the beat's interval deviates from the median interval by more than
  ``irregular_fraction`` (default 20 %) of it; needs ≥ 2 intervals.
* Recording level (:attr:`BeatResult.stats`): ``rate_hz`` = (n − 1) / (t_last − t_first) over the
  peaks, the mean and sample SD (ddof 1) of the intervals, **RMSSD** = √mean(Δinterval²) (≥ 2
  intervals), the number of irregular beats.

A beat is *complete* when its onset and its RT90 crossing lie inside the recording; the mean
and SD of the twitch metrics are over complete beats (SD with ddof 1; NaN with fewer than two).
A :class:`BeatWarning` is issued when fewer than two complete beats are found.

Tissue metrics (:func:`add_shortening`, :func:`add_force_metrics`)
------------------------------------------------------------------
* **fractional_shortening_pct**: 100 · (L_d − L_min) / L_d of a tissue length trace L (µm),
  L_d = L at onset, L_min = the spline minimum of L within the beat (onset → RT90 crossing).
  For pillar beats L is the pillar-centre distance (rest distance − both inward deflections);
  for VP displacement beats the length of the VP grid (see :mod:`core.strain`).
* **active_stress_mN_per_mm2 / passive_stress_mN_per_mm2**: active / diastolic force over the
  tissue cross-section (1 µN/µm² = 1000 mN/mm² = 1 MPa; so mN/mm² = kPa). The cross-section is
  ``cross_section_um2`` if given, else from the tissue width w (measured from the ROI) and the
  entered ``tissue_thickness_um`` t: π/4·w·t (``cross_section_shape="ellipse"``, a circle for
  t = w) or w·t (``"rectangle"``).
* **work_nJ**: work done by the tissue on the two pillars during the contraction, Σ_pillars
  ∫ F dδ from onset to peak (trapezoids over the frames, end points interpolated; for a linear
  pillar this is ½·k·(δ_peak² − δ_onset²)). 1 µN·µm = 1 pJ = 10⁻³ nJ.

Files: :func:`beats_to_csv` writes one signal per file, every column header with its unit
(``active_force_uN``, ``max_contraction_velocity_uN_per_s``, …), then a ``mean`` and an ``sd``
row. Flags (``complete``, ``irregular``) are 0/1; in the ``mean`` row they are the fraction of
beats. ``rmssd_s`` is filled on the ``mean`` row only (a recording-level number).
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings

import numpy as np

from .errors import BeatWarning, InputError, require_positive
from .params import Params, ui
from .atomic import atomic_write_text

__all__ = ["BeatParams", "BeatResult", "BeatWarning", "detect_beats", "beats_to_csv", "beat_columns",
           "add_shortening", "add_force_metrics", "cross_section_um2", "analyse_beats", "write_beat_files",
           "BEAT_KEYS", "TIMING_METRICS"]

#: keys of every per-beat dict (generic names; the CSV header adds units, see :func:`beat_columns`)
BEAT_KEYS = (
    "beat", "signal", "complete", "irregular", "onset_s", "peak_s", "interval_s", "rate_hz", "rate_bpm",
    "peak_value", "diastolic", "amplitude", "time_to_peak_s", "contraction_time_s", "rt50_s", "rt90_s",
    "duration_50_s", "duration_90_s", "max_contraction_velocity", "max_relaxation_velocity",
    "fractional_shortening_pct", "active_stress_mN_per_mm2", "passive_stress_mN_per_mm2", "work_nJ", "note",
)
#: metrics averaged over complete beats (mean and SD rows)
TIMING_METRICS = (
    "peak_value", "diastolic", "amplitude", "time_to_peak_s", "contraction_time_s", "rt50_s", "rt90_s",
    "duration_50_s", "duration_90_s", "max_contraction_velocity", "max_relaxation_velocity",
    "fractional_shortening_pct", "active_stress_mN_per_mm2", "passive_stress_mN_per_mm2", "work_nJ",
)
_FORCE_ONLY = ("active_stress_mN_per_mm2", "passive_stress_mN_per_mm2", "work_nJ")
CROSS_SECTION_SHAPES = ("ellipse", "rectangle")


@dataclasses.dataclass
class BeatParams(Params):
    """Beat detection and beat-metric settings.

    prominence : minimum peak prominence in signal units (None: ``prominence_fraction`` of the
        robust range, 99th − 1st percentile, of the drift-corrected signal).
    prominence_fraction : see above (default 0.3).
    min_interval_s : minimum time between beats (s); default 0.25 s (240 beats/min).
    onset_fraction : onset threshold as a fraction of the amplitude (see the module docstring).
    detrend : remove slow drift with the diastolic baseline (True) or use the global 5th
        percentile as a constant baseline (False).
    irregular_fraction : a beat whose interval differs from the median interval by more than this
        fraction of it is flagged irregular (default 0.2).
    tissue_thickness_um : tissue thickness (µm, along the optical axis) for the stress; with the
        width measured from the ROI it gives the cross-section.
    cross_section_um2 : tissue cross-section (µm²); overrides width × thickness.
    cross_section_shape : "ellipse" (π/4·w·t) or "rectangle" (w·t).
    """

    prominence: float | None = ui(None, label="minimum beat height", min=0, none="automatic", advanced=True,
                                  help="Smallest rise of the signal (µN or µm) that counts as a beat. Automatic: a "
                                       "fraction of the signal's range (below).")
    prominence_fraction: float = ui(0.3, label="minimum beat height (fraction)", min=0.01, max=1, step=0.05,
                                    advanced=True, help="Automatic beat height: this fraction of the signal's range. "
                                                        "Lower it when small beats are missed.")
    min_interval_s: float = ui(0.25, label="shortest time between beats", unit="s", min=0.01, max=60, step=0.05,
                               advanced=True, help="Two peaks closer than this are one beat (0.25 s = 240 beats/min).")
    onset_fraction: float = ui(0.002, label="onset threshold", min=0, max=0.5, step=0.001, advanced=True,
                               help="A beat starts where the signal rises above this fraction of its amplitude.")
    detrend: bool = ui(True, label="remove slow drift", advanced=True,
                       help="Follow a drifting baseline between beats (untick for a constant baseline).")
    irregular_fraction: float = ui(0.2, label="irregular beat tolerance", min=0, max=5, step=0.05, advanced=True,
                                   help="A beat whose interval differs from the median by more than this fraction is "
                                        "flagged irregular.")
    tissue_thickness_um: float | None = ui(None, label="tissue thickness", unit="µm", min=0, max=1e5,
                                           none="unknown", advanced=True,
                                           help="Thickness along the optical axis, for the stress (force / cross-"
                                                "section); the width comes from the ROI.")
    cross_section_um2: float | None = ui(None, label="tissue cross-section", unit="µm²", min=0, max=1e9,
                                         none="from width × thickness", advanced=True,
                                         help="Cross-section for the stress, instead of width × thickness.")
    cross_section_shape: str = ui("ellipse", label="cross-section shape", choices=("ellipse", "rectangle"),
                                  advanced=True, help="Ellipse: π/4 · width · thickness; rectangle: width · thickness.")

    param_prefix = "beats"

    def __post_init__(self):
        if self.cross_section_shape not in CROSS_SECTION_SHAPES:
            raise InputError(f"cross_section_shape must be one of {CROSS_SECTION_SHAPES}, "
                             f"got {self.cross_section_shape!r}.", param="beats.cross_section_shape")
        for name in ("tissue_thickness_um", "cross_section_um2"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number (got {v!r}).", param=f"beats.{name}")
        if not (0 < self.irregular_fraction < 10):
            raise InputError(f"irregular_fraction must be in (0, 10), got {self.irregular_fraction!r}.",
                             param=self.param_of("irregular_fraction"))


@dataclasses.dataclass
class BeatResult:
    """Detected beats of one signal.

    beats : list of per-beat dicts (keys :data:`BEAT_KEYS`).
    mean, sd : metric → mean / sample SD over complete beats (NaN if none / fewer than two);
        ``rate_hz``, ``rate_bpm`` and ``interval_s`` there are the recording-level values.
    stats : recording-level numbers (n_beats, n_complete, n_irregular, rate_hz, rate_bpm,
        interval_mean_s, interval_sd_s, rmssd_s, n_intervals).
    rate_hz : overall beat rate from the peak times (NaN with fewer than two peaks).
    baseline : (T,) baseline used; peaks : (K,) frame indices of the peaks.
    signal_name (e.g. ``force_uN``), unit (e.g. ``uN``), fps.
    notes : sentences for the ``mean`` row (e.g. why the stress columns are empty).
    """

    beats: list
    mean: dict
    rate_hz: float
    baseline: np.ndarray
    peaks: np.ndarray
    signal_name: str = "signal"
    unit: str = ""
    fps: float = 1.0
    sd: dict = dataclasses.field(default_factory=dict)
    stats: dict = dataclasses.field(default_factory=dict)
    notes: list = dataclasses.field(default_factory=list)

    @property
    def n_beats(self) -> int:
        return len(self.beats)

    @property
    def n_complete(self) -> int:
        return int(sum(bool(b["complete"]) for b in self.beats))

    @property
    def quantity(self) -> str:
        """What the signal is (``force``, ``deflection``, ``displacement``, ...), from its name."""
        name = self.signal_name
        if self.unit and name.endswith("_" + self.unit):
            name = name[: -len(self.unit) - 1]
        return name.split("_")[-1] if name else "signal"

    def table(self) -> dict[str, list]:
        """Per-beat columns (generic keys, :data:`BEAT_KEYS`)."""
        return {c: [b[c] for b in self.beats] for c in BEAT_KEYS}

    def to_dict(self) -> dict:
        return _clean({
            "signal": self.signal_name, "unit": self.unit, "n_beats": self.n_beats,
            "n_complete": self.n_complete, "rate_hz": float(self.rate_hz), "stats": self.stats,
            "mean": self.mean, "sd": self.sd, "notes": self.notes, "beats": self.beats,
        })

    def _summarise(self) -> None:
        """(Re)compute ``mean`` and ``sd`` over complete beats (after tissue metrics were added)."""
        complete = [b for b in self.beats if b["complete"]]
        self.mean, self.sd = {}, {}
        for m in TIMING_METRICS:
            vals = np.array([b[m] for b in complete], float)
            vals = vals[np.isfinite(vals)]
            self.mean[m] = float(vals.mean()) if vals.size else float("nan")
            self.sd[m] = float(vals.std(ddof=1)) if vals.size >= 2 else float("nan")
        st = self.stats
        self.mean.update(rate_hz=st.get("rate_hz", float("nan")), rate_bpm=st.get("rate_bpm", float("nan")),
                         interval_s=st.get("interval_mean_s", float("nan")))
        self.sd.update(rate_hz=st.get("rate_sd_hz", float("nan")), rate_bpm=60.0 * st.get("rate_sd_hz", float("nan")),
                       interval_s=st.get("interval_sd_s", float("nan")))


def _clean(v):
    """JSON-safe copy: NaN/inf → None, numpy scalars → Python."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


# -- CSV ---------------------------------------------------------------------------------------------

def beat_columns(result: BeatResult) -> list[tuple[str, str]]:
    """(key, CSV header) pairs for ``result``: every header carries its unit."""
    q, u = result.quantity, result.unit or "units"
    heads = {
        "peak_value": f"peak_{q}_{u}", "diastolic": f"diastolic_{q}_at_onset_{u}", "amplitude": f"active_{q}_{u}",
        "max_contraction_velocity": f"max_contraction_velocity_{u}_per_s",
        "max_relaxation_velocity": f"max_relaxation_velocity_{u}_per_s",
    }
    has_force = any(math.isfinite(b.get(k, float("nan"))) for b in result.beats for k in _FORCE_ONLY)
    cols = []
    for k in BEAT_KEYS:
        if k in _FORCE_ONLY and not has_force:
            continue
        cols.append((k, heads.get(k, k)))
    # the recording-level RMSSD sits right after the interval columns
    i = [k for k, _ in cols].index("rate_bpm") + 1
    cols.insert(i, ("rmssd_s", "rmssd_s"))
    return cols


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (float, np.floating)):
        return f"{v:.6g}" if math.isfinite(v) else ""
    if v is None:
        return ""
    s = str(v)
    return '"' + s.replace('"', '""') + '"' if ("," in s or '"' in s) else s


def beats_to_csv(path, result: BeatResult) -> None:
    """Write one signal's beats to ``path``: one row per beat, then ``mean`` and ``sd`` rows
    (see the module docstring)."""
    if isinstance(result, (list, tuple)):
        raise InputError("beats_to_csv writes one signal per file; call it once per BeatResult.")
    cols = beat_columns(result)
    buf = io.StringIO()
    buf.write(",".join(h for _, h in cols) + "\n")
    for b in result.beats:
        buf.write(",".join(_fmt(b.get(k, float("nan")) if k != "rmssd_s" else float("nan")) for k, _ in cols) + "\n")
    n, st = result.n_beats, result.stats
    if n:
        frac = {"complete": result.n_complete / n, "irregular": st.get("n_irregular", 0) / n}
        note_m = (f"mean over {result.n_complete} complete beat(s) of {n}; interval, rate and RMSSD over "
                  f"{st.get('n_intervals', 0)} interval(s); complete/irregular: fraction of beats")
        note_m = "; ".join([note_m, *result.notes])
        note_s = "sample SD (ddof 1) over the same beats and intervals"
        for label, vals, note in (("mean", result.mean, note_m), ("sd", result.sd, note_s)):
            row = []
            for k, _ in cols:
                if k == "beat":
                    row.append(label)
                elif k == "signal":
                    row.append(_fmt(result.signal_name))
                elif k in frac:
                    row.append(_fmt(float(frac[k])) if label == "mean" else "")
                elif k == "rmssd_s":
                    row.append(_fmt(float(st.get("rmssd_s", float("nan")))) if label == "mean" else "")
                elif k == "note":
                    row.append(_fmt(note))
                else:
                    row.append(_fmt(vals.get(k, float("nan"))))
            buf.write(",".join(row) + "\n")
    atomic_write_text(path, buf.getvalue())


# -- signal helpers ------------------------------------------------------------------------------------

class _Curve:
    """Cubic smoothing spline of a sampled trace: values, derivative, roots and extrema."""

    def __init__(self, t, y, sigma: float):
        from scipy.interpolate import CubicSpline, UnivariateSpline

        self.t = t
        spl = None
        if sigma > 0:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    spl = UnivariateSpline(t, y, k=3, s=t.size * sigma ** 2)
                except Exception:  # noqa: BLE001 - fall back to the interpolating spline
                    spl = None
            if caught:  # FITPACK could not meet the smoothing condition
                spl = None
        if spl is None:
            spl = CubicSpline(t, y)
        self.f = spl
        self.df = spl.derivative()
        self.ys = spl(t)

    def cross(self, i0: int, i1: int, level: float) -> float:
        """First time, scanning from sample ``i0`` towards ``i1``, at which the curve falls to
        ``level``; NaN if it does not inside [i0, i1]."""
        from scipy.optimize import brentq

        ys, t = self.ys, self.t
        step = 1 if i1 >= i0 else -1
        ks = np.arange(i0 + step, i1 + step, step)
        if ks.size == 0:
            return float("nan")
        hit = np.flatnonzero(ys[ks] <= level)
        if hit.size == 0:
            return float("nan")
        k = int(ks[hit[0]])
        kp = k - step
        a, b = (t[k], t[kp]) if t[k] < t[kp] else (t[kp], t[k])
        fa, fb = float(self.f(a)) - level, float(self.f(b)) - level
        if fa == 0:
            return float(a)
        if fb == 0:
            return float(b)
        if fa * fb > 0:  # cannot happen for sample brackets; guard anyway
            return float(t[k])
        return float(brentq(lambda s: float(self.f(s)) - level, a, b, xtol=1e-9))

    def peak(self, i: int) -> tuple[float, float]:
        """(time, value) of the curve's maximum within one frame of sample ``i``."""
        t = self.t
        lo, hi = t[max(i - 1, 0)], t[min(i + 1, t.size - 1)]
        s = np.linspace(lo, hi, 201)
        v = self.f(s)
        j = int(np.argmax(v))
        if 0 < j < s.size - 1:  # refine on the fine grid with a parabola
            a, b, c = v[j - 1], v[j], v[j + 1]
            den = a - 2 * b + c
            off = 0.5 * (a - c) / den if den != 0 else 0.0
            ts = s[j] + off * (s[1] - s[0])
            return float(ts), float(self.f(ts))
        return float(s[j]), float(v[j])

    def slope_extremes(self, a: float, b: float) -> tuple[float, float]:
        """(max, min) of the derivative on [a, b] (10 points per frame)."""
        if not (math.isfinite(a) and math.isfinite(b)) or b <= a:
            return float("nan"), float("nan")
        dt = self.t[1] - self.t[0] if self.t.size > 1 else 1.0
        s = np.linspace(a, b, max(3, int(np.ceil((b - a) / dt * 10)) + 1))
        d = self.df(s)
        return float(d.max()), float(d.min())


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
    busy = np.zeros(x.size, bool)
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


def _noise_sigma(y) -> float:
    """Robust noise std of the diastolic samples (first differences / √2)."""
    amp_all = np.percentile(y, 99) - np.percentile(y, 1)
    dia = y < 0.1 * amp_all
    dd = np.diff(y[dia]) if dia.sum() > 3 else np.diff(y)
    if not dd.size:
        return 0.0
    return float(1.4826 * np.median(np.abs(dd - np.median(dd))) / np.sqrt(2))


def _nan() -> float:
    return float("nan")


# -- detection ---------------------------------------------------------------------------------------

def detect_beats(signal, fps: float, params: BeatParams | None = None, *, name: str = "signal",
                 unit: str = "", warn: bool = True) -> BeatResult:
    """Detect beats in ``signal`` (T,) sampled at ``fps`` (frames/s) and measure twitch metrics
    (see the module docstring for every definition).

    The signal must rise on contraction. ``name`` (e.g. ``force_uN``) and ``unit`` (``uN``) name
    the CSV columns. Tissue metrics are added afterwards by :func:`add_shortening` and
    :func:`add_force_metrics`.
    """
    p = params or BeatParams()
    x = np.asarray(signal, float).ravel()
    fps = require_positive(fps, param="fps", what="frame rate (frames/s)", needed_by="Beat detection")
    if x.size < 5:
        raise InputError(f"Beat detection needs at least 5 samples, got {x.size}.")
    if not np.all(np.isfinite(x)):
        good = np.isfinite(x)
        if good.sum() < 5:
            raise InputError("Beat detection: the signal is (almost) all NaN.")
        x = np.interp(np.arange(x.size), np.flatnonzero(good), x[good])
    from .peaks import find_peaks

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
    peaks = find(x - base)
    base = _baseline(x, peaks, fps, p.detrend)

    def measure(base):
        y = x - base
        sigma = _noise_sigma(y)
        curve = _Curve(t, y, sigma)
        beats = []
        for k, i in enumerate(peaks):
            tp, amp = curve.peak(int(i))
            lo = int(peaks[k - 1]) if k > 0 else 0
            hi = int(peaks[k + 1]) if k + 1 < len(peaks) else T - 1
            ip = int(min(max(int(np.floor(tp * fps)), lo), hi))  # sample at/just before the peak
            thr = max(p.onset_fraction * amp, 3.0 * sigma)
            up = lambda lev: curve.cross(ip + 1, lo, lev) if ip + 1 > lo else _nan()  # noqa: E731
            down = lambda lev: curve.cross(ip, hi, lev) if hi > ip else _nan()  # noqa: E731
            onset = up(thr)
            t10u, t50u, t90u = up(0.1 * amp), up(0.5 * amp), up(0.9 * amp)
            t50d, t10d = down(0.5 * amp), down(0.1 * amp)
            vmax, _ = curve.slope_extremes(onset, tp)
            _, vmin = curve.slope_extremes(tp, t10d)
            base_at = float(np.interp(onset if math.isfinite(onset) else tp, t, base))
            beats.append({
                "beat": k, "signal": name, "complete": bool(math.isfinite(onset) and math.isfinite(t10d)),
                "irregular": False, "onset_s": onset, "peak_s": tp, "interval_s": _nan(), "rate_hz": _nan(),
                "rate_bpm": _nan(), "peak_value": float(amp + np.interp(tp, t, base)), "diastolic": base_at,
                "amplitude": float(amp), "time_to_peak_s": tp - onset, "contraction_time_s": t90u - t10u,
                "rt50_s": t50d - tp, "rt90_s": t10d - tp, "duration_50_s": t50d - t50u,
                "duration_90_s": t10d - t10u, "max_contraction_velocity": vmax,
                "max_relaxation_velocity": -vmin, "fractional_shortening_pct": _nan(),
                "active_stress_mN_per_mm2": _nan(), "passive_stress_mN_per_mm2": _nan(), "work_nJ": _nan(),
                "note": "",
            })
        return beats, y

    beats, y = measure(base)
    if p.detrend and len(beats) >= 1:
        base2 = _quiet_baseline(x, y, t, beats, fps)
        if base2 is not None:
            base = base2
            beats, y = measure(base)

    stats = _interval_stats(beats, p.irregular_fraction)
    res = BeatResult(beats=beats, mean={}, rate_hz=stats["rate_hz"], baseline=base, peaks=np.asarray(peaks, int),
                     signal_name=name, unit=unit, fps=float(fps), stats=stats)
    res._summarise()
    if warn and res.n_complete < 2:
        warnings.warn(f"Only {res.n_complete} complete beat(s) found in {name}; beat rate and mean twitch "
                      "metrics are unreliable (record longer).", BeatWarning, stacklevel=2)
    return res


def _interval_stats(beats: list, irregular_fraction: float) -> dict:
    """Fill interval/rate/irregular per beat; return the recording-level numbers."""
    pt = np.array([b["peak_s"] for b in beats], float)
    iv = np.diff(pt)
    n = len(beats)
    for k, b in enumerate(beats):
        if k > 0:
            b["interval_s"] = float(iv[k - 1])
        elif iv.size:
            b["interval_s"] = float(iv[0])
            b["note"] = "first beat: no beat before it, interval and rate to the next beat"
        else:
            b["note"] = "only one beat: no beat-to-beat interval, rate unknown"
        if math.isfinite(b["interval_s"]) and b["interval_s"] > 0:
            b["rate_hz"] = 1.0 / b["interval_s"]
            b["rate_bpm"] = 60.0 / b["interval_s"]
    n_irr = 0
    if iv.size >= 2:
        med = float(np.median(iv))
        for b in beats:
            if abs(b["interval_s"] - med) > irregular_fraction * med:
                b["irregular"] = True
                n_irr += 1
                b["note"] = "; ".join(s for s in (b["note"], f"interval {b['interval_s']:.3g} s vs median "
                                                             f"{med:.3g} s") if s)
    rate = float((n - 1) / (pt[-1] - pt[0])) if n >= 2 and pt[-1] > pt[0] else _nan()
    return {
        "n_beats": n, "n_complete": int(sum(bool(b["complete"]) for b in beats)), "n_irregular": n_irr,
        "n_intervals": int(iv.size), "rate_hz": rate, "rate_bpm": 60.0 * rate,
        "rate_sd_hz": float(np.std(1.0 / iv, ddof=1)) if iv.size >= 2 and np.all(iv > 0) else _nan(),
        "interval_mean_s": float(iv.mean()) if iv.size else _nan(),
        "interval_sd_s": float(iv.std(ddof=1)) if iv.size >= 2 else _nan(),
        "rmssd_s": float(np.sqrt(np.mean(np.diff(iv) ** 2))) if iv.size >= 2 else _nan(),
        "irregular_fraction": float(irregular_fraction),
    }


# -- tissue metrics -----------------------------------------------------------------------------------

def cross_section_um2(params: BeatParams, width_um: float | None) -> tuple[float | None, str]:
    """Tissue cross-section (µm²) and a sentence saying where it came from (None without the
    inputs: give ``cross_section_um2``, or ``tissue_thickness_um`` with a measured width)."""
    if params.cross_section_um2 is not None:
        return float(params.cross_section_um2), "entered"
    if params.tissue_thickness_um is None:
        return None, ("no stress: give the tissue thickness (tissue_thickness_um) or its cross-section "
                      "(cross_section_um2)")
    if width_um is None or not math.isfinite(width_um) or width_um <= 0:
        return None, "tissue width unknown (no ROI): no stress"
    w, th = float(width_um), float(params.tissue_thickness_um)
    if params.cross_section_shape == "ellipse":
        return math.pi / 4.0 * w * th, f"ellipse pi/4 x width {w:.4g} um x thickness {th:.4g} um"
    return w * th, f"rectangle width {w:.4g} um x thickness {th:.4g} um"


def _beat_window(b) -> tuple[float, float]:
    end = b["peak_s"] + b["rt90_s"] if math.isfinite(b["rt90_s"]) else float("nan")
    return b["onset_s"], end


def add_shortening(result: BeatResult, length_um, fps: float | None = None) -> None:
    """Fractional shortening (%) of every beat from a tissue length trace (T,) µm."""
    L = np.asarray(length_um, float)
    fps = fps or result.fps
    t = np.arange(L.size) / fps
    if L.size < 4 or not np.all(np.isfinite(L)):
        return
    short = np.percentile(L, 95) - L  # rises on contraction, ~0 in diastole
    curve = _Curve(t, short, _noise_sigma(short))
    for b in result.beats:
        on, end = _beat_window(b)
        if not math.isfinite(on):
            continue
        end = min(end, t[-1]) if math.isfinite(end) else t[-1]
        i0, i1 = int(np.ceil(on * fps)), int(np.floor(end * fps))
        if i1 <= i0:
            continue
        _, s_max = curve.peak(i0 + int(np.argmax(short[i0:i1 + 1])))
        s_on = float(curve.f(on))
        L_dia = float(np.percentile(L, 95)) - s_on
        if L_dia > 0:
            b["fractional_shortening_pct"] = 100.0 * (s_max - s_on) / L_dia
    result._summarise()


def _work_uN_um(t, F, d, a: float, b: float) -> float:
    """∫ F dδ from time a to b: trapezoids over the frames inside, end points from cubic
    interpolation (the peak lies between frames)."""
    from scipy.interpolate import CubicSpline

    inner = (t > a) & (t < b)
    tt = np.concatenate([[a], t[inner], [b]])
    FF = np.concatenate([[CubicSpline(t, F)(a)], F[inner], [CubicSpline(t, F)(b)]])
    dd = np.concatenate([[CubicSpline(t, d)(a)], d[inner], [CubicSpline(t, d)(b)]])
    return float(np.sum(0.5 * (FF[1:] + FF[:-1]) * np.diff(dd)))


def add_force_metrics(result: BeatResult, force, area_um2: float | None = None) -> None:
    """Work per beat (nJ) on both pillars and, with a cross-section (µm²), active and passive
    stress (mN/mm²) for the beats of a force signal (``force`` is a :class:`core.pillars.ForceTrace`)."""
    if force is None or not force.has_force:
        return
    t = np.asarray(force.time_s, float)
    for b in result.beats:
        on, tp = b["onset_s"], b["peak_s"]
        if math.isfinite(on) and tp > on:
            w = (_work_uN_um(t, force.force_left_uN, force.deflection_left_um, on, tp)
                 + _work_uN_um(t, force.force_right_uN, force.deflection_right_um, on, tp))
            b["work_nJ"] = 1e-3 * w
        if area_um2 is not None and area_um2 > 0:
            b["active_stress_mN_per_mm2"] = 1e3 * b["amplitude"] / area_um2
            b["passive_stress_mN_per_mm2"] = 1e3 * b["diastolic"] / area_um2
    result._summarise()


# -- the track pipeline's beat stage -------------------------------------------------------------------

def analyse_beats(displacement_um, tracks, force=None, pillar_tracks=None, roi=None,
                  params: BeatParams | None = None) -> tuple[dict, dict]:
    """Beats of the pillar force (or deflection without a stiffness) and of the VP displacement,
    with shortening, stress and work; and the tissue geometry used.

    displacement_um : (T,) mean VP displacement (µm). tracks : the VP :class:`Tracks`.
    force : :class:`ForceTrace` or None; pillar_tracks : :class:`PillarTracks` or None.
    roi : (K, 2) ROI polygon [y, x] px (for the width) or None.

    Returns ``({"force" | "deflection": BeatResult, "displacement": BeatResult}, tissue)`` with
    ``tissue`` = {width (see :func:`core.strain.tissue_width_um`), cross_section_um2,
    cross_section (how it was obtained), pillar_rest_distance_um, vp_rest_length_um}.
    """
    from .strain import tissue_width_um, vp_length_um

    p = params or BeatParams()
    fps = tracks.fps
    results: dict[str, BeatResult] = {}
    tissue: dict = {}
    span = None
    L0 = None
    if pillar_tracks is not None:
        c = pillar_tracks.centers_rest_px
        L0 = float(np.hypot(*(c[1] - c[0]))) * pillar_tracks.pixel_size_um
        span = (float(c[0] @ tracks.axis_yx), float(c[1] @ tracks.axis_yx))
        tissue["pillar_rest_distance_um"] = L0
    width = tissue_width_um(roi, tracks.axis_yx, tracks.pixel_size_um, span_px=span)
    tissue["width"] = ({k: v for k, v in width.items() if k.endswith("width_um")} if width else None)
    area, how = cross_section_um2(p, width["width_um"] if width else None)
    tissue["cross_section_um2"], tissue["cross_section"] = area, how
    if force is not None:
        if force.has_force:
            res = detect_beats(force.force_uN, fps, p, name="force_uN", unit="uN")
            results["force"] = res
        else:
            defl = 0.5 * (force.deflection_left_um + force.deflection_right_um)
            res = detect_beats(defl, fps, p, name="deflection_um", unit="um")
            results["deflection"] = res
        if L0 is not None:
            add_shortening(res, L0 - force.deflection_left_um - force.deflection_right_um)
        add_force_metrics(res, force, area)
        if area is None and force.has_force:
            res.notes.append(how)
        if L0 is None:
            res.notes.append("no pillar positions: no fractional shortening")
    disp = detect_beats(displacement_um, fps, p, name="mean_displacement_um", unit="um")
    L_vp = vp_length_um(tracks)
    if L_vp is not None:
        tissue["vp_rest_length_um"] = float(L_vp[tracks.reference_frame])
        add_shortening(disp, L_vp)
    results["displacement"] = disp
    return results, tissue


def write_beat_files(out_dir, results: dict) -> dict:
    """``beats.csv`` (the pillar signal: force, else deflection; the VP displacement without
    pillars) and ``beats_displacement.csv`` (VP displacement, when pillars were tracked).
    Returns {file name: signal name}."""
    from pathlib import Path

    out = Path(out_dir)
    written = {}
    primary = results.get("force") or results.get("deflection")
    disp = results.get("displacement")
    if primary is not None:
        beats_to_csv(out / "beats.csv", primary)
        written["beats.csv"] = primary.signal_name
        if disp is not None:
            beats_to_csv(out / "beats_displacement.csv", disp)
            written["beats_displacement.csv"] = disp.signal_name
    elif disp is not None:
        beats_to_csv(out / "beats.csv", disp)
        written["beats.csv"] = disp.signal_name
    return written
