"""Effect diagnosis: score tests on the residual, refits, and the acceptance rule.

For a fitted model with weighted residual r and weighted Jacobian J_p (training frames), a
candidate effect with parameters q (null q₀) has the signature J_q = ∂r/∂q at (p̂, q₀),
a finite difference from the null value (one-sided, in the allowed direction, for
parameters bounded at their null such as β ≥ 0 or η ≥ 0; central otherwise). What the
current free parameters can already produce is projected out,

    J̃_q = J_q − J_p (J_pᵀJ_p)⁻¹ J_pᵀ J_q,

and the score is the part of ‖r‖² that J̃_q explains (a linear least-squares step c,
sign-constrained for one-sided parameters):  S = (‖r‖² − ‖r + J̃_q c‖²)/κ, with κ the noise
variance inflation. With correctly weighted white noise and no missing effect S ~ χ²(dim q),
so ``p_value = chi2.sf(S, dim q)``; the fraction ``explained = S κ/‖r‖²`` is reported too.

Distinguishability: ``remaining`` = min over q's columns of ‖J̃_q‖²/‖J_q‖², the fraction of the
signature the base parameters *cannot* mimic. Below ``min_remaining`` the effect is "not
distinguishable with these data" and is neither refitted nor claimed.

Only candidates with p < ``alpha`` that explain at least ``min_explained`` of ‖r‖² (linearly)
are refitted, at most ``n_refit`` of them.

Acceptance of a refit (base + accepted effects + candidate, all free): ΔBIC below
−``bic_threshold`` (BIC with the effective sample size n/κ and unknown noise scale), the
held-out residual reduced by at least ``min_heldout_gain`` (relative, 1 − √(χ² ratio) of the
noise-weighted held-out χ² of displacements and pillar deflections: :func:`heldout_gain`, so
an effect that fixes the force counts), and at least one effect
parameter away from its null value by ``min_z`` standard errors; and no independent
measurement of the run contradicts it (``FitEffect.check`` with ``FitProblem.evidence``: a
``rigid_drift`` that the static background does not show is rejected).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import lsq_linear
from scipy.stats import chi2 as chi2_dist

from .optimiser import FitResult, Objective, least_squares_fit
from .library import FIT_EFFECTS, resolve_effect
from .options import DiagnoseOptions
from .problem import FitProblem, FreeParam


@dataclasses.dataclass
class CandidateScore:
    """Score-test result of one candidate effect."""

    effect: str
    keys: list
    statistic: float
    dof: int
    log10_p: float
    explained: float
    remaining: float
    distinguishable: bool
    linear_values: dict
    note: str = ""
    projected: np.ndarray | None = dataclasses.field(default=None, repr=False)
    params: list = dataclasses.field(default_factory=list, repr=False)

    def to_dict(self) -> dict:
        return {
            "effect": self.effect, "statistic": round(float(self.statistic), 4), "dof": self.dof,
            "log10_p": round(float(self.log10_p), 3), "fraction_explained": round(float(self.explained), 5),
            "signature_remaining_after_projection": round(float(self.remaining), 5),
            "distinguishable": bool(self.distinguishable),
            "linear_estimate": {k: float(v) for k, v in self.linear_values.items()}, "note": self.note,
        }


@dataclasses.dataclass
class RefitOutcome:
    """A full refit with one or more effects added (jointly) and the acceptance decision.

    ``at_bound``: effect parameters that ended at a bound of their range even after it was
    widened once ({key: bound}); such an effect is not "found" — ``absorbed_um`` is the RMS
    reduction (held out, else training) it bought by absorbing misfit. ``widened``: {key: [old,
    new]} bounds widened on the way.
    """

    effects: list
    fit: FitResult
    delta_bic: float
    heldout_gain: float
    train_gain: float
    z: dict
    accepted: bool
    reason: str
    at_bound: dict = dataclasses.field(default_factory=dict)
    widened: dict = dataclasses.field(default_factory=dict)
    absorbed_um: float | None = None
    evidence: dict = dataclasses.field(default_factory=dict)

    @property
    def effect(self) -> str:
        """The effect name, or the names joined with " + " for a joint refit."""
        return " + ".join(self.effects)

    def to_dict(self) -> dict:
        return {
            "effect": self.effect, "effects": list(self.effects), "delta_bic": round(float(self.delta_bic), 3),
            "heldout_gain": _r(self.heldout_gain), "train_gain": _r(self.train_gain),
            "z": {k: round(float(v), 3) for k, v in self.z.items()}, "accepted": bool(self.accepted),
            "reason": self.reason, "rms_train_um": _r(self.fit.rms_train_um), "rms_heldout_um": _r(self.fit.rms_heldout_um),
            "force_rms_train_uN": _r(self.fit.force_rms_train_uN),
            "effect_parameters": {k: {"value": float(self.fit.values[k]), "sigma": float(self.fit.sigma.get(k, math.nan))}
                                  for k in self.fit.free if k.split(".", 1)[0] in self.effects},
            "at_bound": {k: float(v) for k, v in self.at_bound.items()},
            "widened": {k: [float(a), float(b)] for k, (a, b) in self.widened.items()},
            "absorbed_um": _r(self.absorbed_um), "evidence": dict(self.evidence),
        }


def _r(x, nd=6):
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def effect_free_params(problem: FitProblem, values: dict, effect: str) -> list[FreeParam]:
    return [FreeParam.from_resolved(r) for r in resolve_effect(effect, problem.context(values))]


def _signature_plan(problem: FitProblem, fit: FitResult, effect: str):
    """The stepped points of ``effect``'s signature at ``fit``: (objective, θ at the null,
    parameters, [(column, [(θ, coefficient)], denominator)], the points' values)."""
    params = effect_free_params(problem, fit.values, effect)
    values = dict(fit.values)
    for p in params:
        values[p.key] = p.null
    obj = Objective(problem, params, values, exclude_penalties=(effect,))
    x0 = np.asarray([p.to_theta(p.null) for p in params], float)
    plan = []
    for j, p in enumerate(params):
        h = p.step
        lo, hi = p.theta_bounds
        room = [hi - x0[j]] if p.direction >= 0 else []
        room += [x0[j] - lo] if p.direction <= 0 else []
        room = [r for r in room if np.isfinite(r) and r > 0]
        if room:  # a step scaled by the data may not leave the parameter's allowed range
            h = min(h, 0.5 * min(room))
        if p.direction != 0:
            xp = x0.copy()
            xp[j] += p.direction * h
            plan.append((j, [(xp, 1.0)], p.direction * h))
        else:
            xp, xm = x0.copy(), x0.copy()
            xp[j] += h
            xm[j] -= h
            plan.append((j, [(xp, 1.0), (xm, -1.0)], 2 * h))
    vals = [obj.values(x) for _, pts, _ in plan for x, _ in pts]
    return obj, x0, params, plan, vals


def _signature_from(obj, x0, plan, vals, preds) -> np.ndarray:
    r0 = obj.fun(x0)
    J = np.empty((r0.size, len(plan)))
    res = iter([obj.residual(v, pred) for v, pred in zip(vals, preds)])
    for j, pts, den in plan:
        if len(pts) == 1:
            J[:, j] = (next(res) - r0) / den
        else:
            J[:, j] = (next(res) - next(res)) / den
    return J


def signature(problem: FitProblem, fit: FitResult, effect: str) -> tuple[np.ndarray, list[FreeParam]]:
    """(n, d) weighted-residual signature J_q of ``effect`` at the fit, and its parameters.

    The columns are derivatives with respect to the *transformed* parameters (forward
    differences for one-sided parameters, central otherwise).
    """
    return signatures(problem, fit, [effect])[effect]


def signatures(problem: FitProblem, fit: FitResult, effects: list[str]) -> dict:
    """:func:`signature` of several effects: all their stepped points from one pass of forward
    sensitivities along the fit's run (each point its own run to the integrator's tolerance,
    so a signature does not depend on the others computed with it). {effect: (J_q, params)}."""
    plans = {e: _signature_plan(problem, fit, e) for e in effects}
    points = [v for e in effects for v in plans[e][4]]
    preds = iter(problem.predict_near(dict(fit.values), points)) if points else iter(())
    out = {}
    for e in effects:
        obj, x0, params, plan, vals = plans[e]
        out[e] = (_signature_from(obj, x0, plan, vals, [next(preds) for _ in vals]), params)
    return out


def _basis(J: np.ndarray, rtol: float = 1e-9) -> np.ndarray:
    if J.size == 0:
        return np.zeros((J.shape[0], 0))
    U, s, _ = np.linalg.svd(J, full_matrices=False)
    keep = s > rtol * (s[0] if s.size else 0.0)
    return U[:, keep]


def score_candidates(problem: FitProblem, fit: FitResult, candidates: list[str],
                     options: DiagnoseOptions | None = None) -> list[CandidateScore]:
    """Score every candidate effect against the residual of ``fit`` (best first)."""
    opt = options or DiagnoseOptions()
    # scores use the data rows only: penalty rows differ between the fit and a candidate
    n = problem.weighted_residual(fit.prediction).size
    U = _basis(fit.jac[:n])
    r = fit.resid[:n]
    rr = float(r @ r)
    kappa = problem.noise.inflation
    out = []
    why_not = {}
    for name in candidates:
        spec = FIT_EFFECTS.get(name)
        why_not[name] = spec.prepare(problem, fit) if spec is not None and spec.prepare is not None else None
    sigs = signatures(problem, fit, [c for c in candidates if not why_not[c]])
    for name in candidates:
        spec = FIT_EFFECTS.get(name)
        why = why_not[name]
        if why:  # the effect says it is not a candidate on these data (e.g. spatial CV)
            out.append(CandidateScore(name, [], 0.0, 0, 0.0, 0.0, 0.0, False, {}, why))
            continue
        Jq, params = sigs[name]
        Jq = Jq[:n]
        Jt = Jq - U @ (U.T @ Jq)
        norms = np.sum(Jq**2, axis=0)
        rem = np.where(norms > 0, np.sum(Jt**2, axis=0) / np.where(norms > 0, norms, 1.0), 0.0)
        remaining = float(np.min(rem)) if rem.size else 0.0
        # linear step c minimising ‖r + J̃ c‖, sign-constrained for one-sided parameters
        lb = np.array([0.0 if p.direction > 0 else -np.inf for p in params])
        ub = np.array([0.0 if p.direction < 0 else np.inf for p in params])
        if np.all(norms == 0):
            c = np.zeros(len(params))
            explained_ss = 0.0
        else:
            colscale = np.sqrt(np.where(np.sum(Jt**2, axis=0) > 0, np.sum(Jt**2, axis=0), 1.0))
            sol = lsq_linear(Jt / colscale, -r, bounds=(lb, ub), method="bvls")
            c = sol.x / colscale
            explained_ss = max(rr - float(np.sum((r + Jt @ c) ** 2)), 0.0)
        stat = explained_ss / kappa
        d = len(params)
        log10p = float(chi2_dist.logsf(stat, d) / math.log(10))
        if not math.isfinite(log10p):
            log10p = -999.0
        lin = {}
        for p, cj in zip(params, c):
            th = p.to_theta(p.null) + cj
            lo, hi = p.theta_bounds
            lin[p.key] = p.from_theta(float(np.clip(th, lo, hi)))
        start = (problem.effect_config.get(name) or {}).get("start")
        if start:  # a prepared effect's own (regularised) linear estimate
            lin.update({k: v for k, v in start.items() if k in lin})
        dist = remaining >= opt.min_remaining
        note = ""
        if not dist:
            note = (f"not distinguishable with these data: the base parameters reproduce "
                    f"{100 * (1 - remaining):.1f} % of its signature")
        elif spec is not None and spec.min_signature and explained_ss > 0:
            why = _below_noise(problem, r, Jt @ c, spec.min_signature)
            if why:
                dist, note = False, why
        out.append(CandidateScore(name, [p.key for p in params], stat, d, log10p,
                                  explained_ss / rr if rr > 0 else 0.0, remaining, dist, lin, note,
                                  projected=Jt, params=params))
    out.sort(key=lambda s: (s.log10_p, -s.statistic))
    return out


def _below_noise(problem: FitProblem, r: np.ndarray, step: np.ndarray, min_signature: float) -> str | None:
    """Why a candidate's linear step ``step`` (weighted, data rows) is below the noise, or None:
    it must explain ≥ ``min_signature`` noise variances per component of the displacement block
    or of the pillar-deflection block."""
    nd = problem.n_disp()
    per = []
    for sl, w in ((slice(0, nd), 1.0), (slice(nd, r.size), problem.deflection_weight)):
        n = r[sl].size
        if n:  # the deflection block is weighted by deflection_weight: back to noise variances
            per.append(max(float(r[sl] @ r[sl]) - float(np.sum((r[sl] + step[sl]) ** 2)), 0.0) / n / w**2)
    if max(per, default=0.0) >= min_signature:
        return None
    floor = problem.noise.sigma_disp_um * math.sqrt(2.0)
    return (f"below the noise: its linear estimate changes the VP displacements by "
            f"{math.sqrt(per[0]) * floor:.3g} µm RMS (noise floor {floor:.3g} µm) and the pillar deflections by "
            f"{math.sqrt(per[-1]) if len(per) > 1 else 0.0:.2g} noise σ")


def _evidence(problem: FitProblem, prediction=None) -> dict:
    """``problem.evidence`` plus what a refit's ``prediction`` implies for it
    (``model_deflection_ratio``: the model's pillar deflection ratio, see
    :func:`~.base.deflection_ratio`)."""
    ev = dict(problem.evidence)
    if prediction is not None and getattr(prediction, "deflection_um", None) is not None and "deflection_ratio" in ev:
        from .base import deflection_ratio  # noqa: PLC0415

        r, _ = deflection_ratio(prediction.deflection_um)
        if np.isfinite(r):
            ev["model_deflection_ratio"] = r
    return ev


def contradiction(problem: FitProblem, effect: str, values: dict, sigma: dict | None = None,
                  prediction=None, linear: bool = False) -> str | None:
    """Why the run's independent measurements (``problem.evidence``) contradict ``effect`` at
    ``values`` (``FitEffect.check``; with ``prediction``, the refit's model output), or None.
    ``linear``: ``values`` are a score test's linear estimate (checks allow for its bias)."""
    spec = FIT_EFFECTS.get(effect)
    if spec is None or spec.check is None or not problem.evidence:
        return None
    ev = _evidence(problem, prediction)
    if linear:
        ev["linear_estimate"] = True
    return spec.check(values, sigma or {}, ev)


def evidence_comparison(problem: FitProblem, effect: str, values: dict, sigma: dict | None = None,
                        prediction=None) -> str | None:
    """The sentence comparing ``effect`` at ``values`` with the run's independent measurement
    (``FitEffect.compare``: both numbers with their uncertainties), or None."""
    spec = FIT_EFFECTS.get(effect)
    if spec is None or spec.compare is None or not problem.evidence:
        return None
    c = spec.compare(values, sigma or {}, _evidence(problem, prediction))
    return None if c is None else c["text"]


def bic_delta(problem: FitProblem, old: FitResult, new: FitResult) -> float:
    """ΔBIC (new − old) with effective sample size n/κ and unknown noise scale."""
    n_eff = max(old.n_resid / problem.noise.inflation, 2.0)
    dk = new.n_params - old.n_params
    if old.chi2 <= 0 or new.chi2 <= 0:
        return 0.0
    return float(n_eff * math.log(new.chi2 / old.chi2) + dk * math.log(n_eff))


def joint_linear(fit: FitResult, scores: list[CandidateScore]) -> tuple[dict, float]:
    """Linear estimates of several candidates *together* and the share of ‖r‖² they explain:
    the sign-constrained least-squares step along their stacked projected signatures (the
    single estimates double-count what two effects share, or miss what they only explain
    together)."""
    cols = [s.projected for s in scores if s.projected is not None]
    params = [p for s in scores if s.projected is not None for p in s.params]
    # the data rows the scores were taken on (an accepted field's penalty rows follow them)
    r = fit.resid[: cols[0].shape[0]] if cols else fit.resid
    rr = float(r @ r)
    if not cols or not params or rr <= 0:
        out = {}
        for s in scores:
            out.update(s.linear_values)
        return out, max((s.explained for s in scores), default=0.0)
    J = np.column_stack(cols)
    lb = np.array([0.0 if p.direction > 0 else -np.inf for p in params])
    ub = np.array([0.0 if p.direction < 0 else np.inf for p in params])
    n2 = np.sum(J**2, axis=0)
    scale = np.sqrt(np.where(n2 > 0, n2, 1.0))
    c = lsq_linear(J / scale, -r, bounds=(lb, ub), method="bvls").x / scale
    out = {}
    for p, cj in zip(params, c):
        lo, hi = p.theta_bounds
        out[p.key] = p.from_theta(float(np.clip(p.to_theta(p.null) + cj, lo, hi)))
    explained = max(rr - float(np.sum((r + J @ c) ** 2)), 0.0) / rr
    return out, explained


def joint_gate(problem: FitProblem, fit: FitResult, scores: list[CandidateScore],
               options: DiagnoseOptions | None = None) -> tuple[bool, dict, str]:
    """Whether a joint refit of ``scores`` is worth its cost: together they must explain (linearly)
    significantly more of ‖r‖² than the best of them alone — p < ``alpha`` for the extra part
    (χ² with the other effects' dimension) and at least ``min_explained`` more. Returns (worth
    it, joint linear values, why)."""
    opt = options or DiagnoseOptions()
    values, explained = joint_linear(fit, scores)
    n = next((s.projected.shape[0] for s in scores if s.projected is not None), fit.resid.size)
    rr = float(fit.resid[:n] @ fit.resid[:n])
    best = max(scores, key=lambda s: s.explained)
    extra = explained - best.explained
    dof = sum(s.dof for s in scores) - best.dof
    stat = max(extra, 0.0) * rr / problem.noise.inflation
    log10p = float(chi2_dist.logsf(stat, max(dof, 1)) / math.log(10)) if stat > 0 else 0.0
    ok = extra >= opt.min_explained and log10p < math.log10(opt.alpha)
    why = (f"together {100 * explained:.2f} % of ‖r‖² against {100 * best.explained:.2f} % for {best.effect} alone "
           f"(extra log10 p = {max(log10p, -999.0):.1f})")
    return ok, values, why


def heldout_chi2(problem: FitProblem, fit: FitResult) -> float:
    """Held-out χ² of ``fit`` with pure noise weights: displacements and pillar deflections, each
    in units of its own noise (not the fit's re-weighted force block). It decides whether a
    refit generalises (:func:`heldout_gain`) and which passing refit wins: not the held-out
    displacement RMS alone, in which an effect that fixes the force (a softer pillar, a lever)
    gains nothing, and not the re-weighted χ², in which a large force misfit of every candidate
    outweighs the displacements. NaN without held-out frames."""
    if not problem.heldout.any():
        return math.nan
    r = heldout_residual(problem, fit)
    return float(r @ r)


def heldout_residual(problem: FitProblem, fit: FitResult) -> np.ndarray:
    """Held-out residual of ``fit`` with pure noise weights (displacements and pillar
    deflections, each in units of its own noise); its squared norm is :func:`heldout_chi2`."""
    rh = problem.weighted_residual(fit.prediction, problem.heldout)
    c = problem.row_scale(problem.heldout)
    return rh / c if rh.size == c.size else rh


Z_PAIRED = 2.0
"""Paired-test threshold (standard errors) of the loop: refits whose held-out χ² is within it of
the best are tied (``loop._choose``), and a displacement block worse by more than it vetoes an
acceptance carried by the force evidence (:func:`force_evidence`)."""


def paired_z(new: np.ndarray, ref: np.ndarray, kappa: float) -> float:
    """How many standard errors the χ² of residual ``new`` exceeds that of ``ref`` (the same
    components): Δχ² / √(κ Σ dᵢ²) with dᵢ = newᵢ² − refᵢ², κ ≥ 1 the noise correlation
    inflation — the paired test of the loop's tie rule. 0 when they are identical."""
    d = np.asarray(new, float) ** 2 - np.asarray(ref, float) ** 2
    se = math.sqrt(max(float(kappa), 1.0) * float(d @ d))
    return float(np.sum(d)) / se if se > 0 else 0.0


def force_residual(problem: FitProblem, fit: FitResult, frames: np.ndarray | None = None) -> np.ndarray | None:
    """Held-out (default) pillar-deflection residual of ``fit`` in units of its honest noise
    (:meth:`~.problem.Noise.deflection_sigma`: tracking scatter and the model's discretisation
    error), flattened; None without deflections or frames."""
    f = problem.heldout if frames is None else frames
    m = problem.measured
    pred = fit.prediction
    if not problem.has_deflection or pred is None or pred.deflection_um is None or not np.any(f):
        return None
    d = m.deflection_um[f]
    return ((d - np.asarray(pred.deflection_um)[f]) / problem.noise.deflection_sigma(d)).ravel()


def force_evidence(problem: FitProblem, old: FitResult, new: FitResult, need: float) -> tuple[bool, str]:
    """Whether the pillar force, judged on its own, shows that ``new`` explains what ``old``
    misses: (carried, text).

    The held-out χ² pools ~100 displacement components per deflection sample, so a refit that
    fixes the force hardly moves it. The force is its own evidence when the fit weights it as
    such (``deflection_weight`` > 1, the balanced default; with pure noise weights the fit
    trades the force for the displacements and the pooled χ² is the likelihood it maximises),
    in units of its honest noise (:func:`force_residual`: on clean synthetic data the model's
    discretisation error of ~2–3 % of the deflection is 2–5× the tracking scatter). Only the
    misfit above that noise can be explained: ``old``'s force χ² must exceed its expectation n
    by ``Z_PAIRED`` standard errors √(2nκ), and that excess must fall by ``need`` (as an RMS: 1 −
    √(excess_new/excess_old)); the displacements must not get significantly worse (paired test,
    :func:`paired_z` ≤ ``Z_PAIRED``)."""
    if not problem.deflection_weight > 1.0:
        return False, ""
    a, b = force_residual(problem, old), force_residual(problem, new)
    if a is None or b is None or a.size != b.size:
        return False, ""
    n, kappa = a.size, max(float(problem.noise.inflation), 1.0)
    ca, cb = float(a @ a), float(b @ b)
    se = math.sqrt(2.0 * n * kappa)
    if not ca - n > Z_PAIRED * se:
        return False, (f"force within its noise (held-out χ²/n = {ca / n:.2g} with the model's own deflection "
                       f"error of {100 * problem.noise.deflection_rel_error:.2g} %)")
    g = 1.0 - math.sqrt(max(cb - n, 0.0) / (ca - n))
    hd = problem.heldout
    nd = problem.n_disp(hd)
    ra = heldout_residual(problem, old)[:nd]
    rb = heldout_residual(problem, new)[:nd]
    zd = paired_z(rb, ra, kappa)
    text = (f"force misfit above its noise {-100 * g:+.1f} % (held-out χ²/n {ca / n:.3g} → {cb / n:.3g}), "
            f"displacements z = {zd:+.1f}")
    return bool(g >= need and zd <= Z_PAIRED), text


def heldout_gain(problem: FitProblem, old: FitResult, new: FitResult) -> float:
    """1 − √(χ²_new / χ²_old) of the held-out χ² (:func:`heldout_chi2`): the relative reduction
    of the held-out residual's norm (for displacements alone, of its RMS). NaN without held-out
    frames."""
    a, b = heldout_chi2(problem, old), heldout_chi2(problem, new)
    if not (math.isfinite(a) and a > 0 and math.isfinite(b)):
        return math.nan
    return 1.0 - math.sqrt(b / a)


def _rms_change(old: FitResult, new: FitResult) -> str:
    """'held-out RMS a → b µm, force c → d µN' for the reason strings."""
    held = math.isfinite(old.rms_heldout_um) and math.isfinite(new.rms_heldout_um)
    a, b = (old.rms_heldout_um, new.rms_heldout_um) if held else (old.rms_train_um, new.rms_train_um)
    out = f"{'held-out' if held else 'training'} RMS {a:.4g} → {b:.4g} µm"
    fa = old.force_rms_heldout_uN if held else old.force_rms_train_uN
    fb = new.force_rms_heldout_uN if held else new.force_rms_train_uN
    if fa is not None and fb is not None and math.isfinite(fa) and math.isfinite(fb):
        out += f", force {fa:.3g} → {fb:.3g} µN"
    return out


def _at_bound(p: FreeParam, value: float, rel: float = 0.01) -> float | None:
    """The bound ``value`` sits at (within ``rel`` of the null-to-bound distance in θ), or None."""
    th, th0 = p.to_theta(value), p.to_theta(p.null)
    lo, hi = p.theta_bounds
    for b, side in ((lo, p.lower), (hi, p.upper)):
        if not math.isfinite(b) or b == th0:
            continue
        if abs(th - b) <= rel * abs(b - th0):
            return float(side)
    return None


def _hard_bounds(key: str) -> tuple[float, float]:
    """The model's own bounds of an effect parameter (``core.model.EFFECTS``; ±inf if none)."""
    from .library import model_effect_specs  # noqa: PLC0415

    effect, name = key.split(".", 1)
    spec = model_effect_specs().get(effect)
    ps = (getattr(spec, "parameters", None) or {}).get(name) if spec is not None else None
    if ps is None and hasattr(spec, "param_spec"):  # layout-named parameters of a field effect
        ps = spec.param_spec(name)
    lo = getattr(ps, "lower", None)
    hi = getattr(ps, "upper", None)
    return (-math.inf if lo is None else float(lo)), (math.inf if hi is None else float(hi))


def _physical_bound(key: str, bound: float) -> bool:
    """Whether ``bound`` is one of the effect's physical answers (``FitEffect.physical_bounds``,
    e.g. a contractility multiplier of 0: a region without active tension), not a sign of misfit."""
    spec = FIT_EFFECTS.get(key.split(".", 1)[0])
    return spec is not None and any(math.isclose(bound, b, abs_tol=1e-12) for b in spec.physical_bounds)


def _widen(p: FreeParam, bound: float) -> FreeParam | None:
    """``p`` with the range on ``bound``'s side doubled (in θ, from the null value), within the
    model's own bounds; None when it cannot be widened."""
    lo_h, hi_h = _hard_bounds(p.key)
    if p.transform == "log":
        lo_h = max(lo_h, 1e-12)
        new = p.null * (bound / p.null) ** 2
    else:
        new = p.null + 2.0 * (bound - p.null)
    upper_side = bound >= p.null
    new = min(new, hi_h) if upper_side else max(new, lo_h)
    if p.transform == "log" and new <= 0:
        return None
    if (upper_side and not new > p.upper * (1 + 1e-9)) or (not upper_side and not new < p.lower - 1e-9 * abs(p.lower)):
        return None
    return dataclasses.replace(p, upper=new) if upper_side else dataclasses.replace(p, lower=new)


def _z_scores(new: FitResult, eparams: list[FreeParam]) -> dict:
    z = {}
    for p in eparams:
        s = new.sigma.get(p.key, math.nan)
        d = p.to_theta(new.values[p.key]) - p.to_theta(p.null)
        s_theta = s / abs(new.values[p.key]) if p.transform == "log" and new.values[p.key] else s
        z[p.key] = abs(d) / s_theta if s_theta and math.isfinite(s_theta) and s_theta > 0 else (math.inf if d else 0.0)
    return z


def refit_with(problem: FitProblem, fit: FitResult, score: CandidateScore | list[CandidateScore],
               options: DiagnoseOptions | None = None, linear_values: dict | None = None,
               fit_options=None, E_hold: tuple | None = None) -> RefitOutcome:
    """Refit all free parameters of ``fit`` plus those of one candidate or several candidates
    jointly (started from ``linear_values``, default their joint linear estimate), and decide.

    Acceptance (see the module docstring; k effects at once must cut the held-out RMS by
    1 − (1 − ``min_heldout_gain``)^k, each its share) plus: every added effect has a parameter ≥ ``min_z``
    σ from its null, no independent measurement contradicts it, and no effect parameter ends at
    a bound of its range — a parameter at a bound is widened once (range doubled in θ, within
    the model's limits) and refitted; if it is still there, the effect is reported as absorbing
    misfit (``absorbed_um``), not found. With ``fit_options`` (:class:`~.options.FitOptions`) the
    same holds for a fitted E: a refit whose E ends at an edge of its plausible range
    (:func:`~.base.E_at_edge`: the effect trades with E, e.g. a lever on both pillars) or is
    uncertain by more than ``max_E_sigma`` (:func:`~.base.E_loose`) is redone with E held — at the
    user's prior when one is given, else at ``E_hold`` = (value kPa, where it comes from: the last
    fit that determined E) or the default prior — and judged on that; the reason is kept in
    ``fit.held`` (the report says E is not determined).
    """
    opt = options or DiagnoseOptions()
    scores = [score] if isinstance(score, CandidateScore) else list(score)
    names = [s.effect for s in scores]
    eparams = [p for s in scores for p in effect_free_params(problem, fit.values, s.effect)]
    if linear_values is None:
        linear_values = scores[0].linear_values if len(scores) == 1 else joint_linear(fit, scores)[0]
    start = dict(fit.values)
    for p in eparams:
        v = linear_values.get(p.key, p.null)
        # start a little inside the allowed side for one-sided parameters
        if p.direction != 0 and v == p.null:
            v = p.from_theta(p.to_theta(p.null) + p.direction * p.step)
        start[p.key] = v
    # stage 1: the effects' own parameters with everything else held (cheap, robust when the
    # linear estimate from the signature is far off); stage 2: everything free
    pre = least_squares_fit(problem, eparams, start, max_nfev=opt.max_nfev_effect_only)
    if pre.chi2 < float(fit.resid @ fit.resid):
        start = dict(pre.values)
    new = least_squares_fit(problem, list(fit.params) + eparams, start, max_nfev=opt.max_nfev)
    widened, at_bound = {}, {}
    stuck = {p.key: b for p in eparams if (b := _at_bound(p, new.values[p.key])) is not None
             and not _physical_bound(p.key, b)}
    if stuck:
        wider = []
        for p in eparams:
            q = _widen(p, stuck[p.key]) if p.key in stuck else None
            if q is not None:
                widened[p.key] = (stuck[p.key], q.upper if stuck[p.key] >= p.null else q.lower)
            wider.append(q or p)
        if widened:
            eparams = wider
            new = least_squares_fit(problem, list(fit.params) + eparams, new.values, max_nfev=opt.max_nfev)
        at_bound = {p.key: b for p in eparams if (b := _at_bound(p, new.values[p.key])) is not None
                    and not _physical_bound(p.key, b)}
    # what ``fit`` held stays held (E at its prior) unless the refit freed it
    new.held = {**{k: v for k, v in getattr(fit, "held", {}).items() if k not in new.free}, **new.held}
    why_E = None
    if fit_options is not None and "E_kPa" in new.free:
        from .base import E_at_edge, E_loose, hold_E  # noqa: PLC0415

        why_E = E_at_edge(new, fit_options) or E_loose(new, fit_options)
        if why_E:
            E_at, source = E_hold if E_hold is not None and fit_options.E_kPa is None else (None, None)
            new = hold_E(problem, new, fit_options, f"with {' + '.join(names)}, {why_E}", E_kPa=E_at,
                         source=source, max_nfev=opt.max_nfev)
            at_bound = {p.key: b for p in eparams if (b := _at_bound(p, new.values[p.key])) is not None
                        and not _physical_bound(p.key, b)}
    dbic = bic_delta(problem, fit, new)
    hgain = heldout_gain(problem, fit, new)
    tgain = 1.0 - new.rms_train_um / fit.rms_train_um if fit.rms_train_um > 0 else 0.0
    z = _z_scores(new, eparams)
    reasons = []
    if not dbic < -opt.bic_threshold:
        reasons.append(f"ΔBIC = {dbic:.1f} is not below −{opt.bic_threshold:g}")
    gain = hgain if math.isfinite(hgain) else tgain
    where = "held-out" if math.isfinite(hgain) else "training"
    what = f"{where} χ² (displacements + force)" if math.isfinite(hgain) else f"{where} RMS"
    need = 1.0 - (1.0 - opt.min_heldout_gain) ** len(names)  # each added effect its share
    by_force, ftext = (False, "")
    if not gain >= need and math.isfinite(hgain):
        by_force, ftext = force_evidence(problem, fit, new, need)
    if not gain >= need and not by_force:
        reasons.append(f"{what} changes by {-100 * gain:+.1f} % (need −{100 * need:.0f} % or better"
                       + (f" for {len(names)} effects" if len(names) > 1 else "") + f"; {_rms_change(fit, new)}"
                       + (f"; {ftext}" if ftext else "") + ")")
    for name in names:
        zs = {k: v for k, v in z.items() if k.split(".", 1)[0] == name}
        if not any(v >= opt.min_z for v in zs.values()):
            reasons.append(f"{name}: parameters within {opt.min_z:g} σ of their null value (z = "
                           + ", ".join(f"{v:.2f}" for v in zs.values()) + ")")
        contra = contradiction(problem, name, new.values, new.sigma, new.prediction)
        if contra:
            reasons.append(f"{name}: {contra}" if len(names) > 1 else contra)
    absorbed = None
    if at_bound:
        before = fit.rms_heldout_um if math.isfinite(hgain) else fit.rms_train_um
        after = new.rms_heldout_um if math.isfinite(hgain) else new.rms_train_um
        absorbed = float(before - after)
        parts = []
        for k, b in at_bound.items():
            w = widened.get(k)
            parts.append(f"{k} = {new.values[k]:.4g} at the bound {b:.4g}"
                         + (f" (range widened from {w[0]:.4g})" if w else " (the model's limit)"))
        reasons.append("; ".join(parts) + f": not found — it absorbs misfit ({where} RMS "
                       f"{before:.4g} → {after:.4g} µm) instead of describing an effect")
    accepted = not reasons
    if accepted and by_force:
        reason = (f"accepted on the force: ΔBIC = {dbic:.1f}, {ftext}; pooled {what} only {-100 * gain:+.1f} % "
                  f"({_rms_change(fit, new)})")
    elif accepted:
        reason = f"accepted: ΔBIC = {dbic:.1f}, {what} −{100 * gain:.1f} % ({_rms_change(fit, new)})"
    else:
        reason = "; ".join(reasons)
    if why_E:
        reason += f" [{new.held['E_kPa']}]"
    evidence = {n: t for n in names if (t := evidence_comparison(problem, n, new.values, new.sigma, new.prediction))}
    return RefitOutcome(names, new, dbic, hgain, tgain, z, accepted, reason, at_bound, widened, absorbed, evidence)


def better_than(problem: FitProblem, big: RefitOutcome, small: RefitOutcome, options: DiagnoseOptions) -> tuple[bool, str]:
    """Whether a joint refit ``big`` earns its extra effect over ``small`` (one of its members):
    the acceptance rule's ΔBIC and held-out gain (pooled, or the force's own evidence:
    :func:`force_evidence`) measured from ``small``'s fit."""
    dbic = bic_delta(problem, small.fit, big.fit)
    gain = heldout_gain(problem, small.fit, big.fit)
    what = "held-out χ²"
    if not math.isfinite(gain):
        a, b = small.fit.rms_train_um, big.fit.rms_train_um
        gain, what = (1.0 - b / a if a > 0 else 0.0), "training RMS"
    by_force, ftext = (False, "")
    if not gain >= options.min_heldout_gain and what == "held-out χ²":  # the same rule as the acceptance
        by_force, ftext = force_evidence(problem, small.fit, big.fit, options.min_heldout_gain)
    ok = dbic < -options.bic_threshold and (gain >= options.min_heldout_gain or by_force)
    return ok, (f"ΔBIC = {dbic:.1f} and {what} changes by {-100 * gain:+.1f} % against {small.effect} alone"
                + (f" ({ftext})" if ftext else ""))


def default_candidates(exclude=()) -> list[str]:
    """All library effects the model can simulate, except ``exclude``."""
    from .library import available_effects

    return [e for e in available_effects() if e not in set(exclude)]


__all__ = [
    "DiagnoseOptions", "CandidateScore", "RefitOutcome", "signature", "signatures", "score_candidates", "refit_with",
    "joint_linear", "joint_gate", "better_than", "bic_delta", "default_candidates",
]
