"""The least-squares engine: objective, optimiser, uncertainties and identifiability notes.

:func:`least_squares_fit` fits any :class:`~.problem.FitProblem` for a list of
:class:`~.problem.FreeParam` (the base fit and every refit of the loop use it).

Positive parameters are fitted in log space; the Jacobian is a forward finite difference
with a per-parameter step in the transformed space (stepping inwards at a bound). The
covariance of the transformed parameters is s²·κ·(JᵀJ)⁻¹ with J the weighted Jacobian, s² the
reduced χ² of the fit (so a mis-estimated noise level does not make the errors wrong) and κ
the noise variance-inflation factor for temporally correlated noise.

The residual vector of the objective is the problem's weighted data residual on the training
frames followed by its penalty residuals (:meth:`~.problem.FitProblem.penalty_residual`:
priors and regularisation terms, dimensionless).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from .problem import BASE_DOC as _BASE_DOC
from .problem import FitProblem, FreeParam, Prediction
from ..threads import one_blas_thread  # re-exported: the fit and the loop use it

__all__ = ["FitResult", "Objective", "least_squares_fit", "evaluate", "covariance", "identifiability_notes",
           "one_blas_thread"]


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
    held : parameters deliberately not fitted, {key: why} (e.g. E held at its prior).
    info : how the fit was made (JSON-ready; the base fit: starts tried and the one that won,
        E's separability, the relaxation time, the zero-motion RMS).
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
    held: dict = dataclasses.field(default_factory=dict)
    info: dict = dataclasses.field(default_factory=dict)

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
        for key, why in self.held.items():
            if key in self.values:
                unit, doc = _BASE_DOC.get(key, ("", ""))
                rows.append({"name": key, "value": float(self.values[key]), "sigma": None, "unit": unit,
                             "relative_sigma": None, "doc": f"{doc} — held, not fitted: {why}".lstrip(" —")})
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
            "held": dict(self.held), "info": self.info,
        }


def _f(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# ----------------------------------------------------------------------------------------------
# the generic engine


class Objective:
    """Residual and forward-difference Jacobian in the transformed space.

    The predictions at the stepped points come from one pass of the forward model's
    sensitivities along the run at ``x`` (:meth:`~.problem.FitProblem.predict_near`: the
    same runs to the integrator's tolerance, a fraction of the cost of a run per column) where
    it has them, else from model runs (``use_tangents = False``: runs for every column).
    """

    #: the Jacobian's stepped points from the forward model's sensitivities (predict_near)
    use_tangents = True

    def __init__(self, problem: FitProblem, free: Sequence[FreeParam], base_values: dict,
                 exclude_penalties: Sequence[str] = ()):
        self.problem = problem
        self.free = list(free)
        self.base_values = dict(base_values)
        self.exclude_penalties = tuple(exclude_penalties)
        lo, hi = zip(*(p.theta_bounds for p in self.free)) if self.free else ((), ())
        self.lb = np.asarray(lo, float)
        self.ub = np.asarray(hi, float)
        self.steps = np.asarray([p.step for p in self.free], float)
        self._last_jac = None  # (x, J) of the last Jacobian

    def values(self, x) -> dict:
        v = dict(self.base_values)
        for p, xi in zip(self.free, x):
            v[p.key] = p.from_theta(xi)
        return v

    def fun(self, x):
        v = self.values(x)
        return self.residual(v, self.problem.predict(v))

    def residual(self, values: dict, pred) -> np.ndarray:
        r = self.problem.weighted_residual(pred)
        pen = self.problem.penalty_residual(values, exclude=self.exclude_penalties)
        return np.concatenate([r, pen]) if pen.size else r

    def jac(self, x, f0=None):
        """Forward differences; the stepped points' predictions by
        :meth:`~.problem.FitProblem.predict_near` (or runs on threads, :meth:`~.problem.FitProblem.predict_many`).
        The last Jacobian is kept: asked again at the same ``x`` (the fit's covariance at the
        optimiser's solution, where the optimiser took its last one) it is not recomputed."""
        x = np.asarray(x, float)
        last = self._last_jac
        if last is not None and last[0].shape == x.shape and np.array_equal(last[0], x):
            return last[1].copy()
        J = self._jac(x, f0)
        self._last_jac = (x.copy(), J.copy())
        return J

    def _jac(self, x, f0=None):
        if f0 is None:
            f0 = self.fun(x)
        J = np.empty((f0.size, x.size))
        hs, vals = [], []
        for j in range(x.size):
            h = self.steps[j]
            if x[j] + h > self.ub[j]:
                h = -h
            xp = x.copy()
            xp[j] += h
            hs.append(h)
            vals.append(self.values(xp))
        preds = self.problem.predict_near(self.values(x), vals) if self.use_tangents else self.problem.predict_many(vals)
        for j, (h, v, pred) in enumerate(zip(hs, vals, preds)):
            J[:, j] = (self.residual(v, pred) - f0) / h
        return J


def _interior(x, lb, ub):
    span = np.where(np.isfinite(ub - lb), ub - lb, 1.0)
    eps = 1e-6 * np.maximum(span, 1e-12)
    return np.clip(x, lb + eps, ub - eps)


def least_squares_fit(problem: FitProblem, free: Sequence[FreeParam], start: dict,
                      max_nfev: int = 60, ftol: float = 1e-3, xtol: float = 1e-4) -> FitResult:
    """Fit ``free`` parameters of ``problem`` from ``start`` (a complete values dict).

    ``max_nfev`` bounds the number of trust-region iterations (each costs a model run and a
    Jacobian). Returns a :class:`FitResult` with uncertainties, correlations and held-out errors.
    """
    with one_blas_thread():
        return _least_squares_fit(problem, free, start, max_nfev, ftol, xtol)


def _least_squares_fit(problem, free, start, max_nfev, ftol, xtol) -> FitResult:
    t0 = time.perf_counter()
    calls0 = problem.calls_here()
    obj = Objective(problem, free, start)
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
    return _finish(problem, obj, x, r, J, message, problem.calls_here() - calls0, time.perf_counter() - t0)


def evaluate(problem: FitProblem, values: dict, free: Sequence[FreeParam] = (), with_jac: bool = True) -> FitResult:
    """A :class:`FitResult` for given values (no optimisation), e.g. to score a start point."""
    obj = Objective(problem, free, values)
    x = np.asarray([p.to_theta(values[p.key]) for p in obj.free], float)
    with one_blas_thread():
        r = obj.fun(x)
        J = obj.jac(x, r) if (with_jac and obj.free) else np.zeros((r.size, len(obj.free)))
        return _finish(problem, obj, x, r, J, "evaluated", 0, 0.0)


def covariance(J: np.ndarray, chi2: float, n: int, inflation: float = 1.0, row_scale: np.ndarray | None = None,
               resid: np.ndarray | None = None) -> np.ndarray:
    """Covariance of the fitted (transformed) parameters (pseudo-inverses for rank-deficient J).

    Noise-weighted rows: s²·κ·(JᵀJ)⁻¹ with s² = χ²/(n − p). Rows weighted by ``row_scale`` c
    on top of the noise weighting (e.g. the force block): the sandwich
    s²·κ·A⁻¹ (Jᵀ diag(c²) J) A⁻¹, A = JᵀJ, with s² from the noise-weighted residual r/c — the
    extra weight changes which data decide a parameter, not how noisy those data are.
    """
    p = J.shape[1]
    if p == 0:
        return np.zeros((0, 0))
    dof = max(n - p, 1)
    A_inv = np.linalg.pinv(J.T @ J, rcond=1e-12, hermitian=True)
    if row_scale is None or resid is None or np.all(row_scale == 1.0):
        return A_inv * (chi2 / dof) * inflation
    c = np.asarray(row_scale, float)
    s2 = float(np.sum((resid / c) ** 2)) / dof
    B = J.T @ (J * (c**2)[:, None])
    return A_inv @ B @ A_inv * s2 * inflation


def row_scale_of(problem: FitProblem, n_rows: int) -> np.ndarray:
    """The objective's rows' departure from noise weighting: the problem's data rows, then 1 for
    each penalty row."""
    c = problem.row_scale()
    return np.concatenate([c, np.ones(max(n_rows - c.size, 0))])[:n_rows]


def _finish(problem, obj, x, r, J, message, nfev, elapsed) -> FitResult:
    values = obj.values(x)
    pred = problem.predict(values)
    chi2 = float(r @ r)
    cov = covariance(J, chi2, r.size, problem.noise.inflation, row_scale_of(problem, r.size), r)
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
