"""What is fitted: measured data, noise model, train/held-out split, parameters, residual vector.

The fit compares a *forward model* (anything with ``__call__(values: dict) -> Prediction``)
with measured VP displacements and pillar deflections. Values are a flat dict of physical
parameters: base keys (:data:`BASE_KEYS`) and effect keys ``"effect.param"``.

Residual vector (weighted, dimensionless), for the frames of a split (train or held-out)::

    [ (d_meas − d_sim)(t, node, y|x) / σ_d ,  (δ_meas − δ_sim)(t, left|right) / σ_δ ]

with displacements d in µm relative to the reference frame and pillar deflections δ in µm
(inward positive). With a known pillar stiffness k the deflection block equals the force
residual (F_meas − F_sim)/σ_F in µN with σ_F = k·σ_δ, evaluated at the nominal stiffness
(so that an unequal pair of pillars shows up as unequal deflections).
"""

from __future__ import annotations

import dataclasses
import math
import os
import threading
from typing import Callable, Protocol

import numpy as np

from ..errors import InputError
from ..rundir import RunData
from .library import ResolvedParam


# ----------------------------------------------------------------------------------------------
# measured data


@dataclasses.dataclass
class Measured:
    """Measured data on the model's time base.

    Attributes
    ----------
    time_s : (T,) s.
    disp_um : (T, N, 2) VP displacement (y, x) µm relative to ``reference_frame``.
    rest_um : (N, 2) VP rest positions (y, x) µm.
    row, col : (N,) VP grid indices.
    axis_yx : (2,) unit tissue axis (left → right pillar).
    deflection_um : (T, 2) pillar deflections [left, right] µm, inward positive, or None.
    stiffness_uN_per_um : (k_left, k_right) µN/µm, or None when unknown.
    reference_frame : index of the rest frame.
    node_weight : (N,) weights in [0, 1] of the nodes' displacement residuals (tracking
        quality relative to its median; None = all 1).
    """

    time_s: np.ndarray
    disp_um: np.ndarray
    rest_um: np.ndarray
    row: np.ndarray
    col: np.ndarray
    axis_yx: np.ndarray
    deflection_um: np.ndarray | None = None
    stiffness_uN_per_um: tuple[float, float] | None = None
    reference_frame: int = 0
    node_weight: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return int(self.time_s.size)

    @property
    def n_nodes(self) -> int:
        return int(self.disp_um.shape[1])

    @property
    def fps(self) -> float:
        return float(1.0 / np.median(np.diff(self.time_s))) if self.n_frames > 1 else 1.0

    @property
    def perp_yx(self) -> np.ndarray:
        a = self.axis_yx
        return np.array([a[1], -a[0]])

    @property
    def force_uN(self) -> np.ndarray | None:
        """Tissue force (mean of both pillars at the nominal stiffness), µN."""
        if self.deflection_um is None or self.stiffness_uN_per_um is None:
            return None
        kl, kr = self.stiffness_uN_per_um
        return 0.5 * (kl * self.deflection_um[:, 0] + kr * self.deflection_um[:, 1])

    def peak_disp_um(self) -> float:
        return float(np.max(np.hypot(self.disp_um[..., 0], self.disp_um[..., 1])))

    @classmethod
    def from_run(cls, run: RunData, max_rows: int | None = None, max_cols: int | None = None) -> tuple["Measured", np.ndarray]:
        """Measured data from a run folder; returns (measured, indices of the tracks used).

        ``max_rows``/``max_cols`` subsample the VP grid evenly (keeping the first and last
        row/column) to bound the model size. Tracks off the grid (row or col < 0) are kept
        only when no track has grid indices.
        """
        tr = run.tracks
        idx = np.arange(tr.n_tracks)
        on_grid = (tr.row >= 0) & (tr.col >= 0)
        if on_grid.any():
            idx = idx[on_grid]
            rows = np.unique(tr.row[idx])
            cols = np.unique(tr.col[idx])
            keep_r = _even_subset(rows, max_rows)
            keep_c = _even_subset(cols, max_cols)
            idx = idx[np.isin(tr.row[idx], keep_r) & np.isin(tr.col[idx], keep_c)]
        if idx.size < 2:
            raise InputError(f"{run.path}: need at least 2 tracked particles to fit the model, found {idx.size}.")
        if tr.n_frames < 10:
            raise InputError(f"{run.path}: need at least 10 frames to fit the model, found {tr.n_frames}.")
        sub = tr.subset(idx)
        disp = sub.displacement_um
        defl = None
        stiff = None
        if run.force is not None:
            f = run.force
            if f.time_s.size != tr.n_frames:
                raise InputError(
                    f"{run.path}: force.csv has {f.time_s.size} frames but tracks.csv has {tr.n_frames}; "
                    "re-run 'eht-vp track' so both come from the same video."
                )
            defl = np.column_stack([f.deflection_left_um, f.deflection_right_um]).astype(float)
            if not np.isfinite(defl).all():
                defl = None
            elif f.stiffness_left_uN_per_um and f.stiffness_right_uN_per_um:
                stiff = (float(f.stiffness_left_uN_per_um), float(f.stiffness_right_uN_per_um))
            elif f.has_force:
                with np.errstate(divide="ignore", invalid="ignore"):
                    kl = np.nanmedian(f.force_left_uN / f.deflection_left_um)
                    kr = np.nanmedian(f.force_right_uN / f.deflection_right_um)
                if np.isfinite(kl) and np.isfinite(kr) and kl > 0 and kr > 0:
                    stiff = (float(kl), float(kr))
        if stiff is None and run.summary.get("pillar_stiffness_uN_per_um") is not None:
            k = run.summary["pillar_stiffness_uN_per_um"]
            kl, kr = (k, k) if np.isscalar(k) else k
            stiff = (float(kl), float(kr))
        if defl is not None:
            ref = sub.reference_frame
            defl = defl - defl[ref]
        q = np.clip(np.nan_to_num(np.asarray(sub.quality, float), nan=0.0), 0.0, None)
        med = float(np.median(q)) if q.size else 0.0
        weight = np.clip(q / med, 0.0, 1.0) if med > 0 and np.any(q < med) else None
        m = cls(
            time_s=tr.time_s.astype(float), disp_um=disp, rest_um=sub.positions_um[sub.reference_frame],
            row=sub.row.copy(), col=sub.col.copy(), axis_yx=np.asarray(sub.axis_yx, float),
            deflection_um=defl, stiffness_uN_per_um=stiff, reference_frame=int(sub.reference_frame),
            node_weight=weight,
        )
        return m, idx


def _even_subset(values: np.ndarray, n: int | None) -> np.ndarray:
    """At most ``n`` of the sorted grid indices ``values``, first and last kept.

    Every k-th with the smallest stride k that divides the span, so the kept rows/columns stay
    evenly spaced (an uneven pick such as 15 of 16 columns leaves one double-length element that
    the model cannot match); when no such stride fits, the nearest indices of an even spacing.
    """
    if n is None or values.size <= n:
        return values
    n = max(int(n), 2)
    span = values.size - 1
    for k in range(2, span + 1):
        if span % k == 0 and span // k + 1 <= n:
            if span // k + 1 >= 0.75 * n:
                return values[::k]
            break
    pick = np.unique(np.round(np.linspace(0, span, n)).astype(int))
    return values[pick]


# ----------------------------------------------------------------------------------------------
# activity, beats and the held-out split


def activity_signal(m: Measured) -> np.ndarray:
    """(T,) contraction signal used for beat timing (µm).

    The mean pillar deflection when available (clean and drift-free), otherwise the mean
    deformation of the VP grid (displacement minus its mean over nodes, so that a rigid
    translation of the field of view does not count as activity).
    """
    if m.deflection_um is not None and np.ptp(m.deflection_um.mean(axis=1)) > 0:
        s = m.deflection_um.mean(axis=1)
        s = s - np.median(s)
        if np.max(s) < -np.min(s):  # wrong sign convention in the input: still a beat signal
            s = -s
        return s
    d = m.disp_um - m.disp_um.mean(axis=1, keepdims=True)
    return np.hypot(d[..., 0], d[..., 1]).mean(axis=1)


@dataclasses.dataclass
class Beats:
    """Beat peaks and onsets (frame indices) of the activity signal."""

    peaks: np.ndarray
    onsets: np.ndarray
    rate_hz: float
    amplitude: float

    def to_dict(self) -> dict:
        return {"peaks": self.peaks.tolist(), "onsets": self.onsets.tolist(), "rate_hz": self.rate_hz}


def _last_at_or_below(s: np.ndarray, p: int, level: float) -> int:
    """The last sample at or before ``p`` whose value is ≤ ``level`` (0 when there is none)."""
    i = p
    while i > 0 and s[i] > level:
        i -= 1
    return i


def beat_frames(signal: np.ndarray, fps: float) -> Beats:
    """Beat frames of the fit (not :func:`napari_eht_vp.core.beats.detect_beats`, which measures
    per-beat metrics for the user): peaks (prominence ≥ 30 % of the range, ≥ 0.25 s apart) and onsets (10 % level) of a beat signal."""
    from ..peaks import find_peaks

    s = np.asarray(signal, float)
    k = max(1, int(round(0.01 * fps)))
    if k > 1:
        s = np.convolve(np.pad(s, k, mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="same")[k:-k]
    lo, hi = float(np.percentile(s, 5)), float(np.max(s))
    amp = hi - lo
    if amp <= 0:
        return Beats(np.array([], int), np.array([], int), 0.0, 0.0)
    peaks, _ = find_peaks(s, prominence=0.3 * amp, distance=max(1, int(0.25 * fps)))
    onsets = [_last_at_or_below(s, p, lo + 0.1 * (s[p] - lo)) for p in peaks]
    # the rate from sub-frame times of each rising edge's half-amplitude crossing (linear
    # interpolation): integer peak frames are off by up to ± half a frame each, and with one
    # training beat the rate is not fitted — a 1-frame error in the period (2 % at 50 fps, 1 Hz)
    # shifts the held-out beat by a frame
    times = []
    for p in peaks:
        level = lo + 0.5 * (s[p] - lo)
        i = _last_at_or_below(s, p, level)
        times.append(i + (level - s[i]) / (s[i + 1] - s[i]) if s[i] <= level < s[i + 1] else float(p))
    rate = float(fps / np.median(np.diff(times))) if peaks.size >= 2 else 0.0
    return Beats(np.asarray(peaks, int), np.asarray(onsets, int), rate, amp)


def split_frames(m: Measured, beats: Beats, heldout: str | float = "auto") -> tuple[np.ndarray, np.ndarray, str]:
    """Boolean (T,) train and held-out frame masks and a sentence describing the split.

    ``"auto"``: with ≥ 2 beats the last beat (from the activity minimum before it to the end)
    is held out; otherwise the last 25 % of frames (a contiguous block). A float in (0, 1)
    holds out that fraction at the end; ``"none"`` (or 0) holds out nothing.
    """
    T = m.n_frames
    train = np.ones(T, bool)
    if heldout in ("none", None, 0, 0.0):
        return train, np.zeros(T, bool), "no held-out data (all frames used for the fit)"
    if heldout == "auto" and beats.peaks.size >= 2:
        s = activity_signal(m)
        a, b = beats.peaks[-2], beats.peaks[-1]
        cut = int(a + np.argmin(s[a:b + 1]))
        # start the held-out block at the onset of the last beat if it is later than the minimum
        cut = max(cut, int(beats.onsets[-1]) - max(1, int(0.02 * m.fps)))
        cut = min(max(cut, 5), T - 5)
        train[cut:] = False
        return train, ~train, f"held out the last beat (frames {cut}–{T - 1}); fitted on frames 0–{cut - 1}"
    frac = 0.25 if heldout == "auto" else float(heldout)
    if not 0 < frac < 0.9:
        raise InputError(f"held-out fraction must be in (0, 0.9), got {heldout!r}.")
    cut = int(round(T * (1 - frac)))
    cut = min(max(cut, 5), T - 2)
    train[cut:] = False
    return train, ~train, (
        f"fewer than 2 beats: held out the last {T - cut} frames (frames {cut}–{T - 1}) as a contiguous block"
    )


# ----------------------------------------------------------------------------------------------
# noise


@dataclasses.dataclass
class Noise:
    """Measurement noise estimate.

    ``sigma_disp_um`` / ``sigma_defl_um``: standard deviation of one displacement component /
    one pillar deflection (µm). ``rho``: lag-1 autocorrelation of the displacement noise in
    time; ``inflation`` = (1 + ρ)/(1 − ρ) ≥ 1 is the variance inflation of sums over frames
    (the effective number of independent samples is m / inflation). ``method`` says how.
    ``deflection_rel_error``: the model's own relative error of the simulated pillar deflections
    (its discretisation, :func:`~.base.discretisation_error`; 0 until measured) — part of the
    noise of the force evidence (:meth:`deflection_sigma`), not of the fit's weights.
    """

    sigma_disp_um: float
    sigma_defl_um: float | None
    rho: float
    inflation: float
    method: str
    deflection_rel_error: float = 0.0

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def deflection_sigma(self, deflection_um: np.ndarray) -> np.ndarray:
        """σ (µm) of the measured-minus-simulated deflections ``deflection_um`` (T, 2): the
        tracking scatter and the model's discretisation error ε·|δ| in quadrature."""
        d = np.asarray(deflection_um, float)
        s = float(self.sigma_defl_um or 0.0)
        return np.sqrt(s * s + (float(self.deflection_rel_error) * d) ** 2)


def _rest_segments(activity: np.ndarray, min_len: int) -> list[slice]:
    a = np.asarray(activity, float)
    lo, hi = np.percentile(a, 5), np.max(a)
    quiet = a <= lo + 0.05 * (hi - lo)
    # exclude frames next to active ones (onset/relaxation tails)
    quiet = quiet & np.roll(quiet, 1) & np.roll(quiet, -1)
    segs, start = [], None
    for i, q in enumerate(np.append(quiet, False)):
        if q and start is None:
            start = i
        elif not q and start is not None:
            if i - start >= min_len:
                segs.append(slice(start, i))
            start = None
    return segs


def _hf_sigma(x: np.ndarray) -> float:
    """Noise σ from second differences along axis 0 (white-noise assumption, robust MAD)."""
    d2 = x[2:] - 2 * x[1:-1] + x[:-2]
    if d2.size == 0:
        return 0.0
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float(1.4826 * mad / math.sqrt(6.0))


def _rest_stats(x: np.ndarray, segs: list[slice]) -> tuple[float, float, int]:
    """(σ, lag-1 autocorrelation, n samples) of x (T, K) in rest segments after linear detrending."""
    ss, n, num, den = 0.0, 0, 0.0, 0.0
    for sl in segs:
        y = x[sl]
        L = y.shape[0]
        t = (np.arange(L) - (L - 1) / 2) / max(L, 1)
        A = np.column_stack([np.ones(L), t, t**2]) if L >= 15 else np.column_stack([np.ones(L), t])
        coef, *_ = np.linalg.lstsq(A, y.reshape(L, -1), rcond=None)
        r = y.reshape(L, -1) - A @ coef
        ss += float(np.sum(r**2))
        n += r.size - A.shape[1] * r.shape[1]
        num += float(np.sum(r[1:] * r[:-1]))
        den += float(np.sum(r**2))
    if n <= 0 or den <= 0:
        return 0.0, 0.0, 0
    # the linear detrend biases the lag-1 correlation by about −1/L; correct it roughly
    mean_len = np.mean([s.stop - s.start for s in segs])
    rho = num / den + 1.0 / max(mean_len, 2.0)
    return math.sqrt(ss / n), float(np.clip(rho, 0.0, 0.95)), n


def estimate_noise(m: Measured) -> Noise:
    """Noise of the displacements and deflections.

    Preferred: the scatter in diastolic (rest) stretches after removing a linear trend per
    stretch and node (this also captures temporally correlated tracking noise); fallback:
    second differences over the whole recording (white-noise assumption). Floors avoid
    infinite weights on noise-free (synthetic) data: σ ≥ 0.1 % of the peak displacement.
    """
    fps = m.fps
    segs = _rest_segments(activity_signal(m), max(5, int(0.05 * fps)))
    disp = m.disp_um.reshape(m.n_frames, -1)
    peak = max(m.peak_disp_um(), 1e-6)
    s_rest, rho, n_rest = _rest_stats(disp, segs) if segs else (0.0, 0.0, 0)
    s_hf = _hf_sigma(disp)
    if n_rest >= 10 * max(1, disp.shape[1]) // 2 and n_rest >= 20:
        sd, method = s_rest, f"scatter in {len(segs)} rest stretch(es) ({n_rest} samples)"
        sd = max(sd, s_hf)
    else:
        sd, rho, method = s_hf, 0.0, "second differences (no long rest stretch)"
    sd = max(sd, 1e-3 * peak, 1e-6)
    sdef = None
    if m.deflection_um is not None:
        pk = max(float(np.max(np.abs(m.deflection_um))), 1e-6)
        s_r, _, n_r = _rest_stats(m.deflection_um, segs) if segs else (0.0, 0.0, 0)
        s_h = _hf_sigma(m.deflection_um)
        sdef = max(s_r, s_h) if n_r >= 20 else s_h
        sdef = max(sdef, 1e-3 * pk, 1e-6)
    infl = float(min((1 + rho) / (1 - rho), 50.0))
    return Noise(float(sd), None if sdef is None else float(sdef), float(rho), infl, method)


# ----------------------------------------------------------------------------------------------
# parameters


@dataclasses.dataclass
class FreeParam:
    """A fitted parameter: physical value ↔ transformed fit variable.

    ``transform`` "log": θ = ln(value); "lin": θ = value. ``step``: finite-difference step in θ.
    ``null``: value meaning "effect absent" (None for base parameters). ``direction``: +1/−1
    when the effect parameter can only move up/down from ``null``, 0 otherwise.
    """

    key: str
    lower: float
    upper: float
    transform: str = "lin"
    step: float = 1e-3
    unit: str = ""
    null: float | None = None
    direction: float = 0.0
    doc: str = ""

    def to_theta(self, value: float) -> float:
        v = float(np.clip(value, self.lower, self.upper))
        return math.log(v) if self.transform == "log" else v

    def from_theta(self, theta: float) -> float:
        return math.exp(theta) if self.transform == "log" else float(theta)

    @property
    def theta_bounds(self) -> tuple[float, float]:
        if self.transform == "log":
            return math.log(max(self.lower, 1e-300)), math.log(self.upper)
        return self.lower, self.upper

    @classmethod
    def from_resolved(cls, r: ResolvedParam) -> "FreeParam":
        step = r.step
        return cls(key=r.key, lower=r.lower, upper=r.upper, transform=r.transform, step=step, unit=r.unit,
                   null=r.null, direction=r.direction, doc=r.doc)


#: base-model keys (physical units in the names) in their canonical order
BASE_KEYS = (
    "E_kPa", "gamma_uN_s_per_um", "peak_kPa", "onset_s", "rise_s", "rise_hill", "decay_s",
    "decay_hill", "rate_hz", "pillar_k_uN_per_um", "time_scale",
)

BASE_DOC = {
    "E_kPa": ("kPa", "tissue Young's modulus (homogeneous)"),
    "gamma_uN_s_per_um": ("µN·s/µm", "node drag (global)"),
    "peak_kPa": ("kPa", "peak active tension of the twitch"),
    "onset_s": ("s", "activation time of the first beat"),
    "rise_s": ("s", "half-rise time of the twitch (Hill rise a)"),
    "rise_hill": ("–", "Hill exponent of the rise"),
    "decay_s": ("s", "half-decay time of the twitch (Hill decay b)"),
    "decay_hill": ("–", "Hill exponent of the decay"),
    "rate_hz": ("Hz", "beat rate"),
    "pillar_k_uN_per_um": ("µN/µm", "pillar stiffness (left)"),
    "time_scale": ("–", "time stretch of the hiMCES beat (1 = as simulated)"),
}


def base_free_params(start: dict, fit_rate: bool, fit_k: bool, fit_E: bool = True,
                     fit_hill: bool = True, E_bounds_kPa: tuple[float, float] = (1e-2, 1e4),
                     gamma_ref: float | None = None, twitch_source: str = "hill") -> list[FreeParam]:
    """Free base parameters with bounds around the start ``start``; the drag may range over
    ``gamma_ref`` × [1e-4, 1e4] (``gamma_ref`` default: the start's drag). With
    ``twitch_source="himces"`` the twitch shape is the hiMCES beat: its ``time_scale``
    replaces the Hill rise and decay parameters."""
    out = []

    def add(key, lo, hi, transform, step):
        unit, doc = BASE_DOC[key]
        out.append(FreeParam(key, lo, hi, transform, step, unit, doc=doc))

    if fit_E:
        add("E_kPa", float(E_bounds_kPa[0]), float(E_bounds_kPa[1]), "log", 1e-2)
    g = float(start["gamma_uN_s_per_um"] if gamma_ref is None else gamma_ref)
    add("gamma_uN_s_per_um", g * 1e-4, g * 1e4, "log", 1e-2)
    add("peak_kPa", 1e-4, 1e4, "log", 1e-2)
    period = 1.0 / start["rate_hz"] if start.get("rate_hz", 0) > 0 else 0.5
    add("onset_s", start["onset_s"] - 0.5 * period, start["onset_s"] + 0.5 * period, "lin", 1e-3)
    if twitch_source == "himces":
        add("time_scale", 0.3, 3.0, "log", 1e-2)
    else:
        add("rise_s", 2e-3, 2.0, "log", 1e-2)
        if fit_hill:
            add("rise_hill", 1.0, 12.0, "log", 1e-2)
        add("decay_s", 5e-3, 5.0, "log", 1e-2)
        if fit_hill:
            add("decay_hill", 1.0, 20.0, "log", 1e-2)
    if fit_rate:
        r = start["rate_hz"]
        add("rate_hz", 0.7 * r, 1.4 * r, "log", 1e-4)
    if fit_k:
        add("pillar_k_uN_per_um", 1e-4, 1e4, "log", 1e-2)
    return out


# ----------------------------------------------------------------------------------------------
# forward model and problem


@dataclasses.dataclass
class Prediction:
    """Model output on the measured time base.

    ``disp_um`` (T, N, 2) relative to the reference frame; ``deflection_um`` (T, 2) or None.
    """

    disp_um: np.ndarray
    deflection_um: np.ndarray | None = None
    force_uN: np.ndarray | None = None


class ForwardModel(Protocol):
    """Maps a flat dict of physical parameter values to a :class:`Prediction`."""

    def __call__(self, values: dict) -> Prediction: ...


@dataclasses.dataclass
class FitProblem:
    """Measured data + forward model + noise + split: the least-squares problem.

    ``fixed`` holds values of parameters that are not fitted (e.g. the known pillar
    stiffness, or the thickness); they are merged under the free values for every call.
    ``deflection_weight`` multiplies the weight of the pillar-deflection (force) block
    (1 = pure noise weighting; see :class:`~.options.FitOptions` ``force_weight``).
    ``penalties``: prior/regularisation residuals (:meth:`penalty_residual`). ``train_nodes``:
    bool (N,) nodes whose displacements enter the training residual (None = all; see
    :meth:`with_heldout_nodes`). ``workers``: threads for the Jacobian's simulations and for fits
    run side by side (:meth:`concurrency`; None = the machine's cores for the simulations, one
    more for the fits). ``n_calls`` counts the model calls of all
    threads; :meth:`calls_here` those of the calling thread (a fit's own count while other fits
    run beside it).
    ``effect_config``: per-recording configuration of effects chosen by ``FitEffect.prepare``
    (e.g. a field's layout; passed to the effect through :meth:`context`).
    ``evidence`` holds independent measurements of the run that effects are checked against
    (not fitted): ``background_velocity_um_s`` / ``background_velocity_sigma_um_s`` ((vy, vx)
    µm/s of the static background, ``summary["background"]``) and ``background_n_points``.
    """

    measured: Measured
    model: ForwardModel | Callable[[dict], Prediction]
    noise: Noise
    train: np.ndarray
    heldout: np.ndarray
    split_text: str = ""
    fixed: dict = dataclasses.field(default_factory=dict)
    beats: Beats | None = None
    n_calls: int = 0
    use_deflection: bool = True
    deflection_weight: float = 1.0
    evidence: dict = dataclasses.field(default_factory=dict)
    penalties: list = dataclasses.field(default_factory=list)
    train_nodes: np.ndarray | None = None
    workers: int | None = None
    effect_config: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self._local = threading.local()  # per thread: the last prediction, the thread's call count
        self._count_lock = threading.Lock()
        self._scales = None  # (the measured arrays, their scales) of :meth:`_data_scales`

    def _count(self, n: int = 1) -> None:
        with self._count_lock:
            self.n_calls += n
        self._local.calls = getattr(self._local, "calls", 0) + n

    def concurrency(self) -> int:
        """Threads for independent fits run side by side (a loop step's refits, the base fit's
        starts): ``workers``, else one more than the usable cores (a fit's Python parts hold
        the GIL; the extra thread keeps the cores busy while one of them does)."""
        if self.workers is not None:
            return max(1, int(self.workers))
        try:
            cores = len(os.sched_getaffinity(0))
        except AttributeError:  # pragma: no cover - not on Linux
            cores = os.cpu_count() or 1
        return max(1, cores) + 1

    def calls_here(self) -> int:
        """Model calls made so far by the calling thread (a difference of two readings is the
        count of the work between them, whatever other threads ran meanwhile)."""
        return getattr(self._local, "calls", 0)

    @classmethod
    def from_measured(cls, m: Measured, model, heldout: str | float = "auto",
                      force_weight: float | str = "balanced") -> "FitProblem":
        """The least-squares problem for measured data ``m`` and a forward model.

        Finds the beats, splits train/held-out frames, estimates the noise and fixes the pillar
        stiffness when it is known. ``force_weight``: see :class:`~.options.FitOptions`.
        """
        beats = beat_frames(activity_signal(m), m.fps)
        train, held, text = split_frames(m, beats, heldout)
        noise = estimate_noise(m)
        fixed = {}
        if m.stiffness_uN_per_um is not None:
            kl, kr = m.stiffness_uN_per_um
            fixed["pillar_k_uN_per_um"] = float(kl)
            if abs(kr - kl) > 1e-9 * abs(kl):
                fixed["pillar_k_right_uN_per_um"] = float(kr)
        w = 1.0
        if m.deflection_um is not None:
            if force_weight == "balanced":
                w = math.sqrt(m.n_nodes)  # N nodes × 2 components vs 2 pillars per frame
            else:
                w = float(force_weight)
                if not w > 0:
                    raise InputError(f"force_weight must be > 0 or 'balanced', got {force_weight!r}.")
        return cls(measured=m, model=model, noise=noise, train=train, heldout=held, split_text=text,
                   fixed=fixed, beats=beats, deflection_weight=w)

    def penalty_residual(self, values: dict, exclude=()) -> np.ndarray:
        """Dimensionless penalty residuals appended to the training residual of every fit.

        ``penalties``: callables ``f(values) -> array`` (priors on parameters, regularisation of
        an effect's field); each term adds ``f²`` to χ². Effects of the library contribute their
        ``FitEffect.penalty(values, context)`` when any of their keys is in ``values``. Constant
        length for a given set of keys (the optimiser needs a fixed residual size). ``exclude``:
        effect names whose penalty is left out (a candidate's signature is taken at its null).
        """
        from .library import FIT_EFFECTS  # noqa: PLC0415

        full = {**self.fixed, **values}
        parts = [np.atleast_1d(np.asarray(p(full), float)).ravel() for p in self.penalties]
        present = {k.split(".", 1)[0] for k in full if "." in k}
        ctx = None
        for name in sorted(present - set(exclude)):
            eff = FIT_EFFECTS.get(name)
            if eff is not None and eff.penalty is not None:
                ctx = self.context(full) if ctx is None else ctx
                parts.append(np.atleast_1d(np.asarray(eff.penalty(full, ctx), float)).ravel())
        if not parts:
            return np.zeros(0)
        out = np.concatenate(parts)
        return np.where(np.isfinite(out), out, 1e6)

    def with_heldout_nodes(self, held_nodes: np.ndarray) -> "FitProblem":
        """A copy whose training residual leaves out the nodes ``held_nodes`` (bool (N,) or
        indices): a spatial cross-validation split. Score the held-out nodes with
        ``rms_um(pred, frames, nodes=held_nodes)``; frames stay split as before."""
        held = np.zeros(self.measured.n_nodes, bool)
        held[np.asarray(held_nodes)] = True
        if held.all():
            raise InputError("a spatial split must keep at least one node for training.")
        new = dataclasses.replace(self, train_nodes=~held, penalties=list(self.penalties),
                                  evidence=dict(self.evidence), fixed=dict(self.fixed))
        return new

    # ---------------------------------------------------------------------------------
    def predict(self, values: dict) -> Prediction:
        """Run the forward model (cached for the calling thread's last call)."""
        full = {**self.fixed, **values}
        key = tuple(sorted((k, float(v)) for k, v in full.items() if np.isscalar(v)))
        last = getattr(self._local, "last", None)
        if last is not None and last[0] == key:
            return last[1]
        self._count()
        pred = self.model(full)
        self._local.last = (key, pred)
        return pred

    def predict_many(self, values_list: list) -> list:
        """Run the forward model for several value sets, concurrently on up to ``workers``
        threads (the network model's kernels release the GIL); the one-entry cache of
        :meth:`predict` is left alone."""
        fulls = [{**self.fixed, **v} for v in values_list]
        self._count(len(fulls))
        n = len(fulls) if self.workers is None else int(self.workers)
        n = max(1, min(n, len(fulls), os.cpu_count() or 1))
        if n <= 1:
            return [self.model(v) for v in fulls]
        from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

        with ThreadPoolExecutor(max_workers=n) as ex:
            return list(ex.map(self.model, fulls))

    def predict_near(self, values: dict, values_list: list) -> list:
        """Predictions for several value sets near ``values`` (e.g. a Jacobian's stepped points):
        the same numbers as :meth:`predict_many` (to the integrator's Newton tolerance), but
        where the forward model has ``predict_linearised`` all of them come from one pass of
        forward sensitivities along the run at ``values`` instead of a run each; the rest are
        run by :meth:`predict_many`. One pass counts as one model call."""
        preds = [None] * len(values_list)
        fn = getattr(self.model, "predict_linearised", None)
        if fn is not None and values_list:
            self._count()
            preds = list(fn({**self.fixed, **values}, [{**self.fixed, **v} for v in values_list]))
        missing = [j for j, p in enumerate(preds) if p is None]
        if missing:
            for j, pred in zip(missing, self.predict_many([values_list[j] for j in missing])):
                preds[j] = pred
        return preds

    @property
    def has_deflection(self) -> bool:
        return self.use_deflection and self.measured.deflection_um is not None

    def weighted_residual(self, pred: Prediction, frames: np.ndarray | None = None) -> np.ndarray:
        """Weighted residual vector (measured − simulated)/σ on the given frames (train by default)."""
        f = self.train if frames is None else frames
        m = self.measured
        rd = (m.disp_um[f] - pred.disp_um[f]) / self.noise.sigma_disp_um
        if m.node_weight is not None:
            rd = rd * m.node_weight[None, :, None]
        if self.train_nodes is not None and frames is None:
            rd = rd[:, self.train_nodes]
        parts = [rd.ravel()]
        if self.has_deflection:
            pd = pred.deflection_um
            if pd is None:
                raise InputError("the forward model returned no pillar deflection but the data have one.")
            parts.append((self.deflection_weight * (m.deflection_um[f] - pd[f]) / self.noise.sigma_defl_um).ravel())
        r = np.concatenate(parts)
        if not np.all(np.isfinite(r)):
            r = np.where(np.isfinite(r), r, 1e6)
        return r

    def row_scale(self, frames: np.ndarray | None = None) -> np.ndarray:
        """Per-row factor by which :meth:`weighted_residual` departs from pure noise weighting
        (1 for displacements, ``deflection_weight`` for deflections): the covariance of the
        parameters needs it (:func:`~.optimiser.covariance`)."""
        f = self.train if frames is None else frames
        m = self.measured
        nodes = m.n_nodes if (self.train_nodes is None or frames is not None) else int(np.sum(self.train_nodes))
        parts = [np.ones(int(np.sum(f)) * nodes * 2)]
        if self.has_deflection:
            parts.append(np.full(int(np.sum(f)) * 2, float(self.deflection_weight)))
        return np.concatenate(parts)

    def n_disp(self, frames: np.ndarray | None = None) -> int:
        f = self.train if frames is None else frames
        return int(f.sum()) * self.measured.n_nodes * 2

    def residual_um(self, pred: Prediction) -> np.ndarray:
        """(T, N, 2) displacement residual, measured − simulated, µm."""
        return self.measured.disp_um - pred.disp_um

    def rms_um(self, pred: Prediction, frames: np.ndarray | None = None, nodes: np.ndarray | None = None) -> float:
        """RMS of the vector displacement residual (µm) over the given frames (train by default)
        and nodes (bool (N,) or indices; all by default)."""
        f = self.train if frames is None else frames
        if not np.any(f):
            return float("nan")
        r = self.residual_um(pred)[f]
        if nodes is not None:
            r = r[:, nodes]
        return float(np.sqrt(np.mean(np.sum(r**2, axis=-1))))

    def force_rms_uN(self, pred: Prediction, frames: np.ndarray | None = None) -> float | None:
        f = self.train if frames is None else frames
        m = self.measured
        if m.deflection_um is None or pred.deflection_um is None or not np.any(f):
            return None
        k = m.stiffness_uN_per_um or (1.0, 1.0)
        r = (m.deflection_um[f] - pred.deflection_um[f]) * np.asarray(k)
        return float(np.sqrt(np.mean(r**2)))

    def zero_motion(self) -> dict:
        """RMS of predicting no motion at all (µm; force µN): the yardstick of any fit."""
        m = self.measured
        zero = Prediction(np.zeros_like(m.disp_um), None if m.deflection_um is None else np.zeros_like(m.deflection_um))
        return {"rms_train_um": self.rms_um(zero, self.train),
                "rms_heldout_um": self.rms_um(zero, self.heldout) if self.heldout.any() else None,
                "force_rms_train_uN": self.force_rms_uN(zero, self.train)}

    def context(self, values: dict) -> dict:
        """Scales for effect finite-difference steps (see :mod:`.library`)."""
        d = self._data_scales()
        return {"peak_strain": d["peak_strain"], "E_kPa": values.get("E_kPa", 10.0),
                "rise_s": values.get("rise_s", 0.06), "peak_disp_um": d["peak_disp_um"],
                "duration_s": d["duration_s"], "length_um": d["length_um"], "effect_config": self.effect_config}

    def _data_scales(self) -> dict:
        """The measured data's scales in :meth:`context` (peak strain and displacement, duration,
        length), computed once per set of measured arrays (replacing an array recomputes them;
        the arrays are not changed in place)."""
        m = self.measured
        arrays = (m, m.disp_um, m.rest_um, m.axis_yx, m.time_s)  # held: compared by identity
        hit = self._scales
        if hit is not None and all(a is b for a, b in zip(hit[0], arrays)):
            return hit[1]
        ax = m.rest_um @ m.axis_yx
        length = float(np.ptp(ax)) if m.n_nodes > 1 else 1000.0
        d_ax = m.disp_um @ m.axis_yx
        strain = 0.0
        if m.n_nodes > 1 and length > 0:
            lo, hi = np.argmin(ax), np.argmax(ax)
            strain = float(np.max(np.abs(d_ax[:, hi] - d_ax[:, lo])) / length)
        scales = {"peak_strain": max(strain, 1e-3), "peak_disp_um": m.peak_disp_um(),
                  "duration_s": float(m.time_s[-1] - m.time_s[0]) if m.n_frames > 1 else 1.0,
                  "length_um": max(length, 1.0)}
        self._scales = (arrays, scales)
        return scales
