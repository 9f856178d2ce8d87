"""Spatial fields as fitted effects: layout and smoothness chosen by spatial cross-validation.

A field effect of the model (``contractility_field``: active-tension multipliers;
``activation_field``: activation delays, see :mod:`napari_eht_vp.core.model.field`) has one
parameter per control point of an ``R × C`` layout. How many control points the data support is
decided per recording, before the effect is scored (:meth:`FieldFit.prepare`):

1. the derivatives of the weighted training residual with respect to every control point of the
   finest layout the VP grid allows (``R_f ≤`` VP rows, ``C_f ≤`` VP columns, from the nested
   sequence 1, 2, 3, 5, 9, 17, 33) are taken at the current fit (one model run per control point;
   the response to the multipliers is close to linear), and what the fit's free parameters can
   already produce is projected out;
2. every layout that nests in the finest one (its field is the fine field of its interpolated
   values, :func:`~napari_eht_vp.core.model.field.nesting_matrix`) is a candidate, with every
   smoothness scale τ of a grid: the field's coefficients minimise the linearised
   ``‖r + J̃ P c‖² + ‖D c‖²/τ² + (w·c)²/ε²`` (``D``: first differences normalised so that the sum
   is the mean |∇f|² over the tissue, the same cost at every resolution; ``w``: the field's
   mean, held at the null by ε = 1e-4, so that the tissue's mean tension stays ``peak_kPa``);
3. **spatial cross-validation**: the coefficients are fitted without the displacements of some
   VP nodes and scored on those nodes — interleaved column folds (every 4th VP column) and row
   folds (every 3rd VP row), every node held out once per direction, the pillar deflections
   always in training. Each fold costs a small linear solve (per-node normal equations), so all
   layouts × τ are scored in milliseconds;
4. the layout and τ with the least held-out sum of squares win (among those within 1 % of the
   best gain, the one with the fewest control points, then the smoothest). The field is offered to the
   loop only when (a) it lowers the held-out sum of squares of "no field" by at least
   :attr:`FieldFit.min_cv_gain`, (b) its **signature stands out of the noise**: the part of
   the held-out residual it explains, per displacement component, is at least
   :attr:`FieldFit.min_signature` noise variances (default 2: its RMS effect on the held-out
   VPs ≥ √2 × the noise floor √2·σ per VP) — a field that only reshapes the model's own
   mismatch by about the noise is not claimed — and (c) it
   beats the linear field of the simpler effect (``regional_contractility``'s gradients, the
   cheap first candidate; ``activation_delay``'s wave for the delay field), cross-validated the
   same way, by more than the noise too.

The chosen configuration is stored in ``problem.effect_config[name]`` (rows, cols, tau, the CV
table and a regularised linear start); :meth:`FieldFit.params` and :meth:`FieldFit.penalty` read
it from the fit context, so the refit fits exactly the chosen layout with the chosen smoothness.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from ..model import field as F
from .fitparam import FitParam

#: the nested layout sizes (each divides the next: n − 1 = 0, 1, 2, 4, 8, 16, 32)
NESTED = (1, 2, 3, 5, 9, 17, 33)
#: soft constraint on the field's mean (ε in the module docstring)
MEAN_EPS = 1e-4


@functools.lru_cache(maxsize=256)
def _effect_keys(effect: str, prefix: str, rows: int, cols: int) -> tuple[str, ...]:
    """The fit's ``"effect.key"`` names of a layout's control points, row by row (memoised: pure)."""
    return tuple(f"{effect}.{k}" for k in F.layout_keys(prefix, rows, cols))


@dataclasses.dataclass(frozen=True)
class FieldFit:
    """How a field effect of the model is fitted (see the module docstring).

    effect, prefix : the model effect and its parameter prefix (``m`` / ``t``).
    null, lower, upper : null value and fit bounds of every control point (model units).
    step : finite-difference step (model units) of a control point, or a function of the fit
        context returning one.
    linear : (directions, effect): the linear field another library effect already describes
        (``("xi", "eta")``: the gradients of ``regional_contractility``; ``("xi",)``: the
        travelling wave of ``activation_delay``); the field must beat it by more than the noise.
    taus : smoothness scales τ to cross-validate (units of the field per half tissue length).
    default : layout used when :meth:`prepare` did not run (rows, cols, tau).
    min_cv_gain : least relative reduction of the spatially held-out sum of squares.
    min_signature : least held-out sum of squares explained per displacement component, in
        units of the noise variance (1 = the field's effect is as large as the noise; the
        default 2 = its RMS effect on the held-out VPs ≥ √2 × the noise floor: a field has
        many parameters and reshapes some of any model's own mismatch — measured in
        docs/closed_loop.md §3a).
    parsimony : among layouts within this fraction of the best CV gain, the one with the fewest
        control points (then the smallest τ) is chosen.
    max_rows, max_cols : cap on the finest layout (besides the VP grid).
    """

    effect: str
    prefix: str
    null: float
    lower: float
    upper: float
    step: float | object
    taus: tuple
    linear: tuple = (("xi", "eta"), "regional_contractility")
    default: tuple = (3, 5, 1.0)
    min_cv_gain: float = 0.02
    min_signature: float = 2.0
    max_rows: int = 5
    max_cols: int = 9
    parsimony: float = 0.01
    col_folds: int = 4
    row_folds: int = 3

    # ------------------------------------------------------------------ configuration
    def config(self, context: dict | None) -> dict:
        cfg = ((context or {}).get("effect_config") or {}).get(self.effect)
        if cfg:
            return cfg
        R, C, tau = self.default
        return {"rows": R, "cols": C, "tau": tau}

    def params(self, context: dict | None) -> tuple:
        """The fit parameters of the configured layout (one per control point)."""
        cfg = self.config(context)
        return tuple(FitParam(k, "lin", self.step_for(context), self.lower, self.upper, null=self.null)
                     for k in F.layout_keys(self.prefix, cfg["rows"], cfg["cols"]))

    def step_for(self, context: dict | None) -> float:
        return float(self.step(context or {}) if callable(self.step) else self.step)

    def penalty(self, values: dict, context: dict | None) -> np.ndarray:
        """Smoothness (first differences / τ) and mean (/ε) residuals of the configured layout."""
        cfg = self.config(context)
        R, C = int(cfg["rows"]), int(cfg["cols"])
        c = np.array([float(values.get(k, self.null)) - self.null for k in _effect_keys(self.effect, self.prefix, R, C)])
        tau = float(cfg["tau"])
        smooth = F.difference_matrix(R, C) @ c / tau if math.isfinite(tau) else np.zeros(0)
        return np.concatenate([smooth, [F.mean_weights(R, C) @ c / MEAN_EPS]])

    # ------------------------------------------------------------------ spatial CV
    def fine_layout(self, measured) -> tuple[int, int]:
        rows = np.unique(measured.row).size
        cols = np.unique(measured.col).size
        R = max(n for n in NESTED if n <= min(rows, self.max_rows))
        C = max(n for n in NESTED if n <= min(cols, self.max_cols))
        return R, C

    def prepare(self, problem, fit) -> str | None:
        """Choose the layout and τ by spatial cross-validation at ``fit`` (module docstring).

        Stores the choice in ``problem.effect_config`` and returns None when the field is a
        candidate; otherwise returns why not (in words). An effect already in ``fit`` keeps its
        configuration.
        """
        name = self.effect
        if any(k.startswith(name + ".") for k in fit.values):
            return None
        m = problem.measured
        Rf, Cf = self.fine_layout(m)
        if Rf * Cf < 3:
            return f"the VP grid ({np.unique(m.row).size} × {np.unique(m.col).size}) is too small for a field"
        keys = [f"{name}.{k}" for k in F.layout_keys(self.prefix, Rf, Cf)]
        base = dict(fit.values)
        h = self.step_for(problem.context(base))
        r0 = problem.weighted_residual(problem.predict(base))
        J = np.empty((r0.size, len(keys)))
        # one-sided: the response is close to linear in a control value; the stepped points from
        # one pass of forward sensitivities along the fit's run (each its own run to tolerance)
        stepped = [{**base, k: self.null + h} for k in keys]
        for j, pred in enumerate(problem.predict_near(base, stepped)):
            J[:, j] = (problem.weighted_residual(pred) - r0) / h
        # what the fit's free parameters can already do (data rows of its Jacobian)
        B = fit.jac[: r0.size]
        if B.size:
            U, s, _ = np.linalg.svd(B, full_matrices=False)
            U = U[:, s > 1e-9 * s[0]] if s.size and s[0] > 0 else U[:, :0]
            J = J - U @ (U.T @ J)
            r = r0 - U @ (U.T @ r0)
        else:
            r = r0
        table, best, n_held, lin_ss = self._cross_validate(problem, J, r, (Rf, Cf))
        null_ss = table[0]["cv_ss"]
        gain = 1.0 - best["cv_ss"] / null_ss if null_ss > 0 else 0.0
        signature = max(null_ss - best["cv_ss"], 0.0) / max(n_held, 1)  # per component, noise variances
        floor_um = problem.noise.sigma_disp_um * math.sqrt(2.0)
        sig_um = math.sqrt(signature) * floor_um
        cfg = {"rows": best["rows"], "cols": best["cols"], "tau": best["tau"], "cv_gain": gain,
               "signature_rms_um": sig_um, "fine": [Rf, Cf], "cv": table[:8]}
        problem.effect_config[name + ".cv"] = cfg  # for the report, whatever the outcome
        if best["rows"] * best["cols"] <= 1 or gain < self.min_cv_gain:
            return (f"spatial cross-validation (held-out VP columns and rows) prefers no field: best "
                    f"{best['rows']} × {best['cols']} lowers the held-out sum of squares by "
                    f"{100 * max(gain, 0.0):.1f} % (need {100 * self.min_cv_gain:.0f} %)")
        if signature < self.min_signature:
            return (f"below the noise: the best field ({best['rows']} × {best['cols']}) changes the held-out VPs by "
                    f"{sig_um:.3g} µm RMS, less than {math.sqrt(self.min_signature):.2g} × the noise floor {floor_um:.3g} µm "
                    f"(it lowers the spatially held-out sum of squares by {100 * gain:.1f} %)")
        extra = max(lin_ss - best["cv_ss"], 0.0) / max(n_held, 1)
        cfg["beyond_linear_rms_um"] = math.sqrt(extra) * floor_um
        if extra < self.min_signature:
            return (f"a linear field ({self.linear[1]}) does as well: the best field ({best['rows']} × "
                    f"{best['cols']}) changes the spatially held-out VPs by only {math.sqrt(extra) * floor_um:.3g} µm RMS "
                    f"beyond it, less than {math.sqrt(self.min_signature):.2g} × the noise floor {floor_um:.3g} µm")
        # regularised linear estimate on all nodes: the refit's start
        c = best["coef"]
        cfg["start"] = {f"{name}.{k}": float(np.clip(self.null + ci, self.lower, self.upper))
                        for k, ci in zip(F.layout_keys(self.prefix, best["rows"], best["cols"]), c)}
        problem.effect_config[name] = cfg
        return None

    def _cross_validate(self, problem, J, r, fine):
        """CV table (best first, the null first of all) and the winner with its full-data coefficients."""
        m = problem.measured
        N = m.n_nodes
        nd = problem.n_disp()
        T = nd // (2 * N)
        K = J.shape[1]
        Jd = J[:nd].reshape(T, N, 2, K)
        rd = r[:nd].reshape(T, N, 2)
        G_node = np.einsum("tnck,tncl->nkl", Jd, Jd)
        b_node = np.einsum("tnck,tnc->nk", Jd, rd)
        s_node = np.einsum("tnc,tnc->n", rd, rd)
        G_all = G_node.sum(axis=0) + J[nd:].T @ J[nd:]
        b_all = b_node.sum(axis=0) + J[nd:].T @ r[nd:]
        folds = _spatial_folds(m.row, m.col, self.col_folds, self.row_folds)
        parts = [(G_node[f].sum(axis=0), b_node[f].sum(axis=0), float(s_node[f].sum())) for f in folds]
        n_held = sum(int(f.sum()) for f in folds) * T * 2
        null_ss = sum(p[2] for p in parts)
        table = [{"rows": 1, "cols": 1, "tau": 0.0, "cv_ss": null_ss, "coef": np.zeros(1)}]
        Rf, Cf = fine
        # the linear field of the simpler effect (unregularised, like that effect)
        lin_cols = [{"xi": np.tile(F.control_coords(Cf), Rf), "eta": np.repeat(F.control_coords(Rf), Cf)}[d]
                    for d in self.linear[0]]
        Pl = np.column_stack(lin_cols)
        GPl, bPl = Pl.T @ G_all @ Pl, Pl.T @ b_all
        lin_ss = 0.0
        for G_h, b_h, s_h in parts:
            Gh, bh = Pl.T @ G_h @ Pl, Pl.T @ b_h
            c = -_solve(GPl - Gh + 1e-12 * np.eye(len(lin_cols)) * max(np.trace(GPl), 1.0), bPl - bh)
            lin_ss += s_h + 2.0 * float(bh @ c) + float(c @ Gh @ c)
        layouts = [(R, C) for R in NESTED for C in NESTED
                   if R <= Rf and C <= Cf and R * C > 1 and F.nests((R, C), (Rf, Cf))]
        for R, C in layouts:
            P = F.nesting_matrix((Rf, Cf), (R, C))
            D = F.difference_matrix(R, C)
            w = F.mean_weights(R, C)
            GP = P.T @ G_all @ P
            bP = P.T @ b_all
            fold_mats = [(P.T @ G_h @ P, P.T @ b_h, s_h) for G_h, b_h, s_h in parts]
            for tau in tuple(self.taus) + (math.inf,):
                A = np.outer(w, w) / MEAN_EPS**2
                if math.isfinite(tau):
                    A = A + D.T @ D / tau**2
                ss = 0.0
                for G_h, b_h, s_h in fold_mats:
                    c = -_solve(GP - G_h + A, bP - b_h)
                    ss += s_h + 2.0 * float(b_h @ c) + float(c @ G_h @ c)
                table.append({"rows": R, "cols": C, "tau": tau, "cv_ss": ss, "coef": None, "_A": A, "_P": (GP, bP)})
        ranked = sorted(table[1:], key=lambda e: e["cv_ss"])
        best = dict(ranked[0]) if ranked else dict(table[0])
        if ranked:  # parsimony: the simplest layout (then the smoothest τ) within 1 % of the best gain
            tol = self.parsimony * max(null_ss - best["cv_ss"], 0.0)
            near = [e for e in ranked if e["cv_ss"] <= best["cv_ss"] + tol]
            best = dict(min(near, key=lambda e: (e["rows"] * e["cols"], e["tau"])))
        if ranked:
            GP, bP = best["_P"]
            best["coef"] = -_solve(GP + best["_A"], bP)
        clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in e.items()
                  if not k.startswith("_") and k != "coef"} for e in [table[0]] + ranked]
        for e in clean:
            e["cv_ss"] = round(float(e["cv_ss"]), 3)
            e["cv_gain"] = round(1.0 - e["cv_ss"] / null_ss, 5) if null_ss > 0 else 0.0
        return clean, best, n_held, lin_ss


def describe_field(values: dict, prefix: str, unit: str, what: str) -> str:
    """Words for a fitted field: layout, weakest and strongest control points and where they are."""
    tables = F.layout_values(values, prefix, 0.0)
    if not tables:
        return f"uniform {what}"
    parts = []
    for (R, C), t in tables.items():
        def where(i, j):
            along = "middle" if C == 1 else f"{100 * j / (C - 1):.0f} % of the length from the left pillar"
            across = "" if R == 1 else (", top edge" if i == 0 else ", bottom edge" if i == R - 1 else
                                        f", row {i + 1} of {R}")
            return along + across
        lo, hi = np.unravel_index(np.argmin(t), t.shape), np.unravel_index(np.argmax(t), t.shape)
        parts.append(f"{what} field on {R} × {C} control points: lowest {t[lo]:.3g}{unit} at {where(*lo)}, "
                     f"highest {t[hi]:.3g}{unit} at {where(*hi)}")
    return "; ".join(parts)


def _solve(A, b):
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, b, rcond=None)[0]


def _spatial_folds(row, col, n_col_folds: int, n_row_folds: int) -> list[np.ndarray]:
    """Bool (N,) masks of held-out nodes: every ``n_col_folds``-th VP column (interleaved), then
    every ``n_row_folds``-th VP row; folds that would hold out everything are dropped."""
    out = []
    for idx, k in ((col, n_col_folds), (row, n_row_folds)):
        rank = np.searchsorted(np.unique(idx), idx)
        k = min(int(k), int(rank.max()) + 1)
        if k < 2:
            continue
        for f in range(k):
            mask = rank % k == f
            if mask.any() and not mask.all():
                out.append(mask)
    return out


__all__ = ["FieldFit", "NESTED", "MEAN_EPS", "describe_field"]
