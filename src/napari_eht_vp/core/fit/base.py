"""Base-model fit: bounded weighted least squares with Jacobian-based uncertainties.

:func:`fit_base` fits the base model (homogeneous E, global drag γ, synchronous periodic
Hill twitch, linear springs, known pillar stiffness) to a run folder's VP tracks and pillar
deflections. :func:`least_squares_fit` is the generic engine also used when effects are
added (any :class:`~.problem.FitProblem` and list of :class:`~.problem.FreeParam`).

Positive parameters are fitted in log space; the Jacobian is a forward finite difference
with a per-parameter step in the transformed space (stepping inwards at a bound). The
covariance of the transformed parameters is s²·κ·(JᵀJ)⁻¹ with J the weighted Jacobian, s² the
reduced χ² of the fit (so a mis-estimated noise level does not make the errors wrong) and κ
the noise variance-inflation factor for temporally correlated noise.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from ..errors import InputError
from ..rundir import RunData
from ..twitch import HillTwitch
from .problem import (
    FitProblem, FreeParam, Measured, Prediction, activity_signal, base_free_params, detect_beats,
    estimate_noise, split_frames,
)


# ----------------------------------------------------------------------------------------------
# results


@dataclasses.dataclass
class FitResult:
    """A fitted model.

    values : all parameter values (base + effects, physical units).
    free : keys of the fitted parameters (in ``theta`` order); ``params`` their definitions.
    sigma : 1-σ uncertainty of each free parameter (physical units, linearised).
    corr : (p, p) correlation matrix of the free parameters (transformed space).
    chi2 : weighted sum of squares on the training frames; ``n_resid`` its number of terms.
    rms_train_um / rms_heldout_um : RMS vector displacement residual (µm).
    force_rms_train_uN / force_rms_heldout_uN : RMS force residual (µN) when a force is known.
    jac, resid : weighted Jacobian (n_resid, p) and residual (n_resid,) on the training frames.
    notes : identifiability findings in words.
    """

    values: dict
    free: list
    params: list
    theta: np.ndarray
    sigma: dict
    corr: np.ndarray
    chi2: float
    n_resid: int
    rms_train_um: float
    rms_heldout_um: float
    force_rms_train_uN: float | None
    force_rms_heldout_uN: float | None
    chi2_heldout: float
    n_heldout: int
    jac: np.ndarray
    resid: np.ndarray
    prediction: Prediction
    nfev: int
    message: str
    elapsed_s: float
    notes: list = dataclasses.field(default_factory=list)
    problem: FitProblem | None = dataclasses.field(default=None, repr=False)

    @property
    def n_params(self) -> int:
        return len(self.free)

    def effects(self) -> dict:
        """Effect parameters in the model's ``effects`` format: {effect: {param: value}}."""
        out: dict = {}
        for k, v in self.values.items():
            if "." in k:
                e, p = k.split(".", 1)
                out.setdefault(e, {})[p] = v
        return out

    def parameter_table(self) -> list[dict]:
        rows = []
        for p in self.params:
            v = self.values[p.key]
            s = self.sigma.get(p.key, float("nan"))
            rows.append({
                "name": p.key, "value": float(v), "sigma": float(s), "unit": p.unit,
                "relative_sigma": float(s / abs(v)) if v else None, "doc": p.doc,
            })
        return rows

    def to_dict(self) -> dict:
        return {
            "parameters": self.parameter_table(),
            "values": {k: float(v) for k, v in self.values.items() if np.isscalar(v)},
            "correlation": {"names": list(self.free), "matrix": np.round(self.corr, 4).tolist()},
            "chi2_train": float(self.chi2), "n_train": int(self.n_resid),
            "chi2_heldout": float(self.chi2_heldout), "n_heldout": int(self.n_heldout),
            "rms_train_um": float(self.rms_train_um),
            "rms_heldout_um": _f(self.rms_heldout_um),
            "force_rms_train_uN": _f(self.force_rms_train_uN),
            "force_rms_heldout_uN": _f(self.force_rms_heldout_uN),
            "nfev": int(self.nfev), "message": self.message, "elapsed_s": round(self.elapsed_s, 3),
            "identifiability": list(self.notes),
        }


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------------------------
# the generic engine


class _Objective:
    """Residual and finite-difference Jacobian in the transformed space."""

    def __init__(self, problem: FitProblem, free: Sequence[FreeParam], base_values: dict):
        self.problem = problem
        self.free = list(free)
        self.base_values = dict(base_values)
        lo, hi = zip(*(p.theta_bounds for p in self.free)) if self.free else ((), ())
        self.lb = np.asarray(lo, float)
        self.ub = np.asarray(hi, float)
        self.steps = np.asarray([p.step for p in self.free], float)

    def values(self, x) -> dict:
        v = dict(self.base_values)
        for p, xi in zip(self.free, x):
            v[p.key] = p.from_theta(xi)
        return v

    def fun(self, x):
        return self.problem.weighted_residual(self.problem.predict(self.values(x)))

    def jac(self, x, f0=None):
        x = np.asarray(x, float)
        if f0 is None:
            f0 = self.fun(x)
        J = np.empty((f0.size, x.size))
        for j in range(x.size):
            h = self.steps[j]
            if x[j] + h > self.ub[j]:
                h = -h
            xp = x.copy()
            xp[j] += h
            J[:, j] = (self.fun(xp) - f0) / h
        return J


def _interior(x, lb, ub):
    span = np.where(np.isfinite(ub - lb), ub - lb, 1.0)
    eps = 1e-6 * np.maximum(span, 1e-12)
    return np.clip(x, lb + eps, ub - eps)


def least_squares_fit(problem: FitProblem, free: Sequence[FreeParam], start: dict,
                      max_nfev: int = 60, ftol: float = 1e-3, xtol: float = 1e-4) -> FitResult:
    """Fit ``free`` parameters of ``problem`` from ``start`` (a complete values dict).

    ``max_nfev`` bounds the number of trust-region iterations (each costs 1 + p model runs).
    Returns a :class:`FitResult` with uncertainties, correlations and held-out errors.
    """
    t0 = time.perf_counter()
    calls0 = problem.n_calls
    obj = _Objective(problem, free, start)
    x0 = np.asarray([p.to_theta(start[p.key]) for p in obj.free], float)
    if obj.free:
        x0 = _interior(x0, obj.lb, obj.ub)
        res = least_squares(
            obj.fun, x0, jac=lambda x: obj.jac(x), bounds=(obj.lb, obj.ub), method="trf",
            x_scale="jac", max_nfev=max_nfev, ftol=ftol, xtol=xtol, gtol=1e-8,
        )
        x, message = res.x, str(res.message)
        r = obj.fun(x)
        J = obj.jac(x, r)
    else:
        x, message = x0, "nothing to fit"
        r = obj.fun(x)
        J = np.zeros((r.size, 0))
    return _finish(problem, obj, x, r, J, message, problem.n_calls - calls0, time.perf_counter() - t0)


def evaluate(problem: FitProblem, values: dict, free: Sequence[FreeParam] = (), with_jac: bool = True) -> FitResult:
    """A :class:`FitResult` for given values (no optimisation), e.g. to score a start point."""
    obj = _Objective(problem, free, values)
    x = np.asarray([p.to_theta(values[p.key]) for p in obj.free], float)
    r = obj.fun(x)
    J = obj.jac(x, r) if (with_jac and obj.free) else np.zeros((r.size, len(obj.free)))
    return _finish(problem, obj, x, r, J, "evaluated", 0, 0.0)


def covariance(J: np.ndarray, chi2: float, n: int, inflation: float = 1.0) -> np.ndarray:
    """s²·κ·(JᵀJ)⁻¹ with s² = max(χ²/(n − p), 1)… (pseudo-inverse for rank-deficient J)."""
    p = J.shape[1]
    if p == 0:
        return np.zeros((0, 0))
    dof = max(n - p, 1)
    s2 = chi2 / dof
    JTJ = J.T @ J
    return np.linalg.pinv(JTJ, rcond=1e-12, hermitian=True) * s2 * inflation


def _finish(problem, obj, x, r, J, message, nfev, elapsed) -> FitResult:
    values = obj.values(x)
    pred = problem.predict(values)
    chi2 = float(r @ r)
    cov = covariance(J, chi2, r.size, problem.noise.inflation)
    sd_theta = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd_theta, sd_theta)
    corr = np.nan_to_num(corr)
    sigma = {}
    for p, s in zip(obj.free, sd_theta):
        v = values[p.key]
        sigma[p.key] = float(abs(v) * s) if p.transform == "log" else float(s)
    if problem.heldout.any():
        rh = problem.weighted_residual(pred, problem.heldout)
        chi2_h, n_h = float(rh @ rh), int(rh.size)
    else:
        chi2_h, n_h = float("nan"), 0
    fr = FitResult(
        values=values, free=[p.key for p in obj.free], params=list(obj.free), theta=np.asarray(x, float),
        sigma=sigma, corr=corr, chi2=chi2, n_resid=int(r.size),
        rms_train_um=problem.rms_um(pred, problem.train), rms_heldout_um=problem.rms_um(pred, problem.heldout),
        force_rms_train_uN=problem.force_rms_uN(pred, problem.train),
        force_rms_heldout_uN=problem.force_rms_uN(pred, problem.heldout),
        chi2_heldout=chi2_h, n_heldout=n_h, jac=J, resid=r, prediction=pred, nfev=int(nfev),
        message=message, elapsed_s=float(elapsed), problem=problem,
    )
    fr.notes = identifiability_notes(fr)
    return fr


# ----------------------------------------------------------------------------------------------
# identifiability in words

_PAIR_WORDS = {
    frozenset({"E_kPa", "gamma_uN_s_per_um"}): "motion alone fixes their ratio (the relaxation time); the pillar force fixes the scale",
    frozenset({"E_kPa", "peak_kPa"}): "in a uniformly activated strip the pillar force fixes only the net tension "
                                      "(active tension minus E × strain), not each separately",
    frozenset({"peak_kPa", "pillar_k_uN_per_um"}): "without a calibrated pillar stiffness the absolute force scale is not identifiable",
    frozenset({"E_kPa", "pillar_k_uN_per_um"}): "motion fixes only the tissue/pillar stiffness ratio",
    frozenset({"onset_s", "rise_s"}): "the activation time and the rise time trade off (a later, faster rise looks similar)",
    frozenset({"rise_s", "rise_hill"}): "the twitch rise is described by two correlated shape parameters",
    frozenset({"decay_s", "decay_hill"}): "the twitch decay is described by two correlated shape parameters",
}


def identifiability_notes(fit: FitResult, rho_max: float = 0.95, rel_max: float = 0.5) -> list[str]:
    """Sentences on strongly correlated pairs and poorly determined parameters."""
    notes = []
    names = fit.free
    C = fit.corr
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            rho = C[i, j]
            if abs(rho) >= rho_max:
                words = _PAIR_WORDS.get(frozenset({names[i], names[j]}), "the data constrain a combination of them, not each separately")
                notes.append(f"{names[i]} and {names[j]} are strongly correlated (ρ = {rho:+.3f}): {words}.")
    for p in fit.params:
        v, s = fit.values[p.key], fit.sigma.get(p.key, 0.0)
        if p.null is None and v != 0 and s / abs(v) > rel_max:
            notes.append(f"{p.key} is poorly determined ({v:.4g} ± {s:.2g} {p.unit}).")
    if fit.jac.size:
        sv = np.linalg.svd(fit.jac, compute_uv=False)
        if sv[0] > 0 and sv[-1] / sv[0] < 1e-6:
            notes.append(f"the fit is nearly rank-deficient (condition number {sv[0] / max(sv[-1], 1e-300):.2g}).")
    return notes


# ----------------------------------------------------------------------------------------------
# the network model and the problem from a run folder


def effects_from_values(values: dict, skip_null: dict | None = None) -> dict:
    """{effect: {param: value}} from flat ``"effect.param"`` keys (dropping effects at their null)."""
    out: dict = {}
    for k, v in values.items():
        if "." in k:
            e, p = k.split(".", 1)
            out.setdefault(e, {})[p] = float(v)
    if skip_null:
        for e in list(out):
            nulls = skip_null.get(e)
            if nulls and all(abs(out[e][p] - nulls.get(p, math.nan)) == 0 for p in out[e]):
                del out[e]
    return out


class NetworkModel:
    """Forward model backed by :func:`napari_eht_vp.core.model.simulate`.

    ``values`` keys: :data:`~.problem.BASE_KEYS` and ``"effect.param"``. Displacements and
    deflections are returned relative to the simulated reference frame, like the data.
    """

    def __init__(self, network, time_s, reference_frame: int = 0, template=None):
        from ..model import EFFECTS, ModelParams  # noqa: PLC0415

        self.network = network
        self.time_s = np.asarray(time_s, float)
        self.reference_frame = int(reference_frame)
        if template is None:
            # the integrator step: the output interval (≤ 10 ms): integration error ≪ tracking noise
            dt_out = float(np.median(np.diff(self.time_s))) if self.time_s.size > 1 else 0.005
            template = ModelParams(max_dt_s=float(np.clip(dt_out, 0.002, 0.01)))
        self.template = template
        self._nulls = {}
        for name, spec in EFFECTS.items():
            params = getattr(spec, "parameters", None) or {}
            self._nulls[name] = {p: getattr(ps, "null", None) for p, ps in params.items()}

    def model_params(self, values: dict):
        tw = self.template.twitch
        kw = {}
        if isinstance(tw, HillTwitch):
            kw = dataclasses.asdict(tw)
        for key in ("peak_kPa", "onset_s", "rise_s", "rise_hill", "decay_s", "decay_hill", "rate_hz"):
            if key in values:
                kw[key] = float(values[key])
        twitch = HillTwitch(**kw)
        changes = {"twitch": twitch, "effects": effects_from_values(values, self._nulls)}
        for key in ("E_kPa", "gamma_uN_s_per_um", "pillar_k_uN_per_um", "pillar_k_right_uN_per_um", "thickness_um"):
            if key in values:
                changes[key] = float(values[key])
        return dataclasses.replace(self.template, **changes)

    def __call__(self, values: dict) -> Prediction:
        from ..model import simulate  # noqa: PLC0415

        params = self.model_params(values)
        try:
            sim = simulate(self.network, params, self.time_s)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:  # diverging trial point
            if isinstance(exc, InputError):
                raise
            n = self.network_n_nodes()
            bad = np.full((self.time_s.size, n, 2), np.nan)
            return Prediction(bad, np.full((self.time_s.size, 2), np.nan))
        pos = np.asarray(sim.positions_um, float)
        disp = pos - pos[self.reference_frame]
        defl = np.column_stack([sim.deflection_left_um, sim.deflection_right_um]).astype(float)
        defl = defl - defl[self.reference_frame]
        return Prediction(disp, defl, np.asarray(sim.force_uN, float))

    def network_n_nodes(self) -> int:
        for attr in ("n_nodes", "N"):
            if hasattr(self.network, attr):
                return int(getattr(self.network, attr))
        return int(np.asarray(self.network.positions_um).shape[0])


@dataclasses.dataclass
class FitOptions:
    """Options of the base fit (and the loop's refits).

    max_rows / max_cols : subsample the VP grid to at most this many rows / columns (every k-th,
        so the kept ones stay evenly spaced).
    heldout : "auto" | "none" | fraction (see :func:`~.problem.split_frames`).
    fit_hill : also fit the Hill exponents of rise and decay.
    max_nfev : trust-region iterations per fit.
    E_kPa_fixed : when the absolute scale is unidentifiable (no pillar stiffness), E is held here.
    force_weight : extra weight of the pillar-deflection (force) block. 1 = pure noise weighting
        (optimal when the model can describe the data); "balanced" = the force block weighs as
        much in total as the displacement block (a few hundred force samples against tens of
        thousands of displacement samples would otherwise let an imperfect model trade the
        force away for small displacement gains). Statistics (scores, BIC) use the same weights.
    pillar_rim : attach the end connectors on the rims of the pillar tops when the run measured
        their edge radii (``summary["pillar_tracking"]["edge_radius_px"]``; default); False = at
        the pillar centres (the connectors of a pillar meet in one point). Measured on
        model-driven videos whose generator attaches on the rims (5 × 16 VPs, TV-L1, ground
        truth tracks, no effect): base-fit residual 0.056 µm with rim attachment; centre
        attachment cannot reproduce the ends (0.4–0.6 µm at the end columns).
    """

    max_rows: int | None = 8
    max_cols: int | None = 30
    heldout: str | float = "auto"
    fit_hill: bool = True
    max_nfev: int = 40
    E_kPa_fixed: float = 10.0
    force_weight: float | str = 1.0
    pillar_rim: bool = True


def build_problem(run: RunData, options: FitOptions | None = None, model=None) -> FitProblem:
    """The least-squares problem of a run folder (network from the tracks, noise, split).

    ``model``: a forward model to use instead of the network model (tests, custom models).
    The run's ground truth (``summary["truth"]``, ``summary["model"]``) is never read.
    """
    opt = options or FitOptions()
    m, idx = Measured.from_run(run, opt.max_rows, opt.max_cols)
    if model is None:
        from ..model import Network  # noqa: PLC0415
        from ..model.network import _run_pillars  # noqa: PLC0415

        pillars, edge = _run_pillars(run, opt.pillar_rim)
        sub = run.tracks.subset(idx)
        # subsampled grids keep every k-th row/column: renumber them 0, 1, 2, … so that the
        # network connects neighbouring kept rows/columns (holes would mean missing elements)
        sub.row = np.searchsorted(np.unique(sub.row), sub.row)
        sub.col = np.searchsorted(np.unique(sub.col), sub.col)
        network = Network.from_tracks(sub, pillars, pillar_radius_px=edge)
        model = NetworkModel(network, m.time_s, m.reference_frame)
    problem = make_problem(m, model, opt.heldout, opt.force_weight)
    problem.evidence.update(run_evidence(run))
    return problem


def run_evidence(run: RunData) -> dict:
    """Independent measurements in a run folder that effects are checked against
    (:attr:`FitProblem.evidence`): the static background's drift velocity, when measured."""
    bg = (run.summary or {}).get("background") or {}
    out = {}
    if bg.get("velocity_um_s") is not None and int(bg.get("n_points") or 0) > 0:
        out["background_velocity_um_s"] = [float(v) for v in bg["velocity_um_s"]]
        out["background_velocity_sigma_um_s"] = [float(v) for v in bg.get("velocity_sigma_um_s") or (0.0, 0.0)]
        out["background_n_points"] = int(bg["n_points"])
    return out


def make_problem(m: Measured, model, heldout: str | float = "auto", force_weight: float | str = 1.0) -> FitProblem:
    """The least-squares problem for measured data ``m`` and a forward model.

    Detects beats, splits train/held-out frames, estimates the noise and fixes the pillar
    stiffness when it is known.
    """
    beats = detect_beats(activity_signal(m), m.fps)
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
    return FitProblem(measured=m, model=model, noise=noise, train=train, heldout=held, split_text=text,
                      fixed=fixed, beats=beats, deflection_weight=w)


# ----------------------------------------------------------------------------------------------
# informed start


def _twitch_guess(m: Measured, beats) -> HillTwitch:
    """Twitch shape from the activity signal's time to peak and relaxation times."""
    s = activity_signal(m)
    dt = 1.0 / m.fps
    default = HillTwitch()
    if beats.peaks.size == 0:
        return default
    p = int(beats.peaks[0])
    lo = float(np.percentile(s, 5))
    amp = s[p] - lo
    on = int(beats.onsets[0])
    ttp = max((p - on) * dt, 0.03)
    after = s[p:]
    i50 = np.argmax(after <= lo + 0.5 * amp) if np.any(after <= lo + 0.5 * amp) else None
    i90 = np.argmax(after <= lo + 0.1 * amp) if np.any(after <= lo + 0.1 * amp) else None
    d = default.metrics()
    rt50 = i50 * dt if i50 else d["rt50_s"]
    rt90 = i90 * dt if i90 else d["rt90_s"]
    # tension leads the (overdamped) motion a little; scale the default hiPSC-CM shape
    # (cheap closed form instead of HillTwitch.from_metrics' optimisation)
    d0 = default.metrics()
    ttp, rt50 = 0.9 * ttp, 0.9 * rt50
    rise = default.rise_s * float(np.clip(ttp / d0["time_to_peak_s"], 0.2, 5.0))
    decay = default.decay_s * float(np.clip((ttp + rt50) / (d0["time_to_peak_s"] + d0["rt50_s"]), 0.2, 5.0))
    del rt90
    return dataclasses.replace(default, rise_s=rise, decay_s=max(decay, 1.2 * rise))


def _onset_guess(m: Measured, tw: HillTwitch, rate: float) -> float:
    """Activation time maximising the correlation of the twitch with the activity signal."""
    s = activity_signal(m)
    s = s - np.median(s)
    t = m.time_s
    period = 1.0 / rate if rate > 0 else float(t[-1] - t[0] + 1.0 / m.fps)
    ttp = tw.metrics()["time_to_peak_s"]
    from scipy.signal import find_peaks

    pk, _ = find_peaks(s, prominence=0.3 * (np.max(s) - np.min(s)))
    p0 = float(t[int(pk[0])]) if pk.size else float(t[int(np.argmax(s))])
    candidates = np.arange(p0 - ttp - 0.5 * period, p0 - ttp + 0.5 * period, 0.5 / m.fps)
    best, best_c = p0 - ttp, -np.inf
    dt = 1.0 / m.fps
    tau = np.arange(0.0, float(t[-1] - t[0]) + period + 1.0, 0.25 * dt)
    shape = tw.shape(tau)  # one twitch, peak 1

    def periodic(on):
        out = np.zeros_like(t)
        starts = [on] if rate <= 0 else on + np.arange(-1, int(np.ceil((t[-1] - on) * rate)) + 1) / rate
        for t0 in starts:
            out += np.interp(t - t0, tau, shape, left=0.0, right=0.0)
        return out

    for on in candidates:
        f = periodic(float(on) + dt)  # the motion lags the tension by a few ms
        c = float(f @ s) / (np.linalg.norm(f) + 1e-12)
        if c > best_c:
            best, best_c = float(on), c
    return best


def informed_start(problem: FitProblem, options: FitOptions | None = None) -> dict:
    """Start values: beat timing and twitch shape from the activity signal, then a coarse
    grid over stiffness and drag with the tension amplitude set by linear least squares.

    The model response is nearly linear in the active tension, so for each grid point one
    simulation at unit tension gives the best amplitude in closed form.
    """
    opt = options or FitOptions()
    m = problem.measured
    beats = problem.beats or detect_beats(activity_signal(m), m.fps)
    rate = beats.rate_hz
    tw = _twitch_guess(m, beats)
    onset = _onset_guess(m, tw, rate)
    k_known = m.stiffness_uN_per_um is not None
    k = m.stiffness_uN_per_um[0] if k_known else 1.0
    ax = m.rest_um @ m.axis_yx
    length = max(float(np.ptp(ax)), 1.0)
    width = max(float(np.ptp(m.rest_um @ m.perp_yx)), 1.0)
    gamma_c = 0.02 * k / max(m.n_nodes, 1)  # relaxation time ~ N·γ/k ≈ 20 ms
    base = {
        "peak_kPa": 1.0, "onset_s": onset, "rise_s": tw.rise_s, "rise_hill": tw.rise_hill,
        "decay_s": tw.decay_s, "decay_hill": tw.decay_hill, "rate_hz": rate,
    }
    if not k_known:
        base["E_kPa"] = opt.E_kPa_fixed
    grid_E = [3.0, 10.0, 30.0] if k_known else [opt.E_kPa_fixed]
    grid_k = [None] if k_known else [opt.E_kPa_fixed * 1e-3 * width * 20.0 / length * f for f in (0.3, 3.0)]
    best, best_cost = None, np.inf
    for E in grid_E:
        for kk in grid_k:
            kk_eff = k if kk is None else kk
            gc = 0.02 * kk_eff / max(m.n_nodes, 1) if kk is not None else gamma_c
            for g in (0.1 * gc, gc, 10 * gc):
                v = dict(base, E_kPa=E, gamma_uN_s_per_um=g)
                if kk is not None:
                    v["pillar_k_uN_per_um"] = kk
                pred = problem.predict(v)
                a = _unweighted(problem, pred)
                b = _unweighted(problem, Prediction(m.disp_um, m.deflection_um))
                den = float(a @ a)
                if not np.isfinite(den) or den <= 0:
                    continue
                scale = max(float(a @ b) / den, 1e-3)
                if problem.has_deflection and pred.deflection_um is not None:
                    # the measured force is the most direct handle on the tension: take the
                    # amplitude that reproduces the pillar deflections (both blocks are scored)
                    ad = pred.deflection_um[problem.train].ravel()
                    bd = m.deflection_um[problem.train].ravel()
                    dd = float(ad @ ad)
                    if np.isfinite(dd) and dd > 0:
                        scale = max(float(ad @ bd) / dd, 1e-3)
                v["peak_kPa"] = scale
                cost = float(np.sum((b - scale * a) ** 2))
                if cost < best_cost:
                    best, best_cost = v, cost
    if best is None:
        raise InputError("the model produced no valid simulation at any start point; check the pillar positions and units.")
    return best


def _unweighted(problem: FitProblem, pred: Prediction) -> np.ndarray:
    """Weighted output vector (not a residual): prediction/σ on training frames."""
    f = problem.train
    w = problem.measured.node_weight
    d = pred.disp_um[f] / problem.noise.sigma_disp_um
    parts = [(d if w is None else d * w[None, :, None]).ravel()]
    if problem.has_deflection and pred.deflection_um is not None:
        parts.append((problem.deflection_weight * pred.deflection_um[f] / problem.noise.sigma_defl_um).ravel())
    out = np.concatenate(parts)
    return np.where(np.isfinite(out), out, 0.0)


def base_params_for(problem: FitProblem, start: dict, options: FitOptions | None = None) -> list[FreeParam]:
    opt = options or FitOptions()
    k_known = "pillar_k_uN_per_um" in problem.fixed
    rate = start.get("rate_hz", 0.0)
    # the beat rate is fitted only when the training frames hold >= 2 beats; otherwise it stays
    # at the rate measured from the beat timing (the fit could not constrain it)
    n_train_beats = 0
    if problem.beats is not None and problem.beats.peaks.size:
        n_train_beats = int(np.sum(problem.train[problem.beats.peaks]))
    return base_free_params(start, fit_rate=rate > 0 and n_train_beats >= 2,
                            fit_k=not k_known, fit_E=k_known, fit_hill=opt.fit_hill)


def fit_problem_base(problem: FitProblem, options: FitOptions | None = None, start: dict | None = None) -> FitResult:
    """Informed start + least-squares fit of the base parameters of ``problem``."""
    opt = options or FitOptions()
    start = dict(start) if start is not None else informed_start(problem, opt)
    free = base_params_for(problem, start, opt)
    fit = least_squares_fit(problem, free, start, max_nfev=opt.max_nfev)
    if "pillar_k_uN_per_um" not in problem.fixed:
        fit.notes.append(
            f"no calibrated pillar stiffness: E is held at {start['E_kPa']:.3g} kPa and forces/stiffness are "
            "relative (motion fixes only ratios); give the pillar stiffness for absolute values."
        )
    return fit


def fit_base(run: RunData, options: FitOptions | None = None, model=None) -> FitResult:
    """Fit the base model to a run folder (see module docstring).

    Returns a :class:`FitResult`; ``fit.problem`` holds the problem (data, noise, split).
    """
    problem = build_problem(run, options, model=model)
    return fit_problem_base(problem, options)
