"""Effect library for fitting: which parameters of each model effect are fitted, how, and what they mean.

The *mechanics* of every effect (how it changes the simulation) live in
:mod:`napari_eht_vp.core.model` (``EFFECTS``: name → ``EffectSpec`` with ``ParamSpec``
null value, bounds, unit and doc). This module adds what the closed loop needs on top:

* the fit transform of each parameter (``"lin"`` or ``"log"``; ratios such as the pillar
  stiffness ratio are fitted as log-ratios so that 0.5 and 2 are equally far from 1),
* the fit bounds (the model's bounds intersected with a plausible physiological range),
* the finite-difference step used for the effect's *signature* (a small, physically
  meaningful perturbation from the null value, possibly scaled by the fitted base model),
* whether the parameter is one-sided at its null value (``beta >= 0``, ``eta >= 0``), in
  which case the signature is a one-sided derivative and only a positive coefficient counts,
* the wording used in the report (physical meaning and how to read the fitted value).

Adding an effect = adding one :class:`FitEffect` to :data:`FIT_EFFECTS` (or calling
:func:`register_effect`) for an effect that ``core.model.EFFECTS`` simulates.

Not every model effect is a default candidate: the symmetric ``end_stiffness`` and
``active_ends`` are simulated but not registered here; their per-side versions
``anchor_stiffness`` and ``anchor_activation`` are (a symmetric truth is the special case of
equal sides). Contractile anchors absorb discretisation error on effect-free recordings
(measurements in ``docs/closed_loop.md`` §3), which is why the new effects must change the VP
displacements by more than the noise to be candidates (``FitEffect.min_signature``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

from ..errors import InputError

from .fitparam import FitParam, StepFn  # noqa: F401  (re-exported: library.FitParam)


@dataclasses.dataclass(frozen=True)
class FitEffect:
    """A model extension as the loop sees it.

    ``meaning`` is one sentence for the report; ``interpret(values) -> str`` turns fitted
    values into words (units included). ``check(values, sigma, evidence) -> str | None``
    confronts a fitted effect with independent measurements of the run (``evidence``, e.g. the
    background drift, see :attr:`~.problem.FitProblem.evidence`) and returns why they
    contradict it, or None; a contradicted effect is not added. ``compare(values, sigma,
    evidence) -> {"agrees", "reliable", "text"} | None`` states both numbers with their
    uncertainties for the report (whether they agree or not). ``penalty(values, context) ->
    array`` returns dimensionless residuals (a prior, a smoothness term of a field) appended to
    the fit's residual whenever the effect is in the model (see
    :meth:`~.problem.FitProblem.penalty_residual`; ``context`` as for the steps).

    ``params`` may also be a callable ``params(context) -> tuple[FitParam, ...]`` for effects
    whose parameters depend on the recording (a field's layout, :mod:`.fields`);
    ``prepare(problem, fit) -> str | None`` runs before the effect is scored at each step of the
    loop: it may choose such a configuration (``problem.effect_config[name]``, seen by the
    callables through ``context["effect_config"]``; a ``"start"`` dict there is the refit's
    start) or return why the effect is not a candidate now. ``min_signature``: the effect is
    refitted only if its linear estimate explains at least this many noise variances per
    residual component of the displacement block or of the pillar-deflection block (1 = it
    changes the data by as much as the noise; None = no such requirement).
    ``physical_bounds``: bound values of the effect's parameters that are physical answers, not
    misfit (a contractility multiplier of 0 is a region without active tension): a parameter
    ending there is neither widened nor reported as absorbing misfit.
    ``refines``: the simpler effect this one generalises (a field → its linear gradient): when
    both are candidates at a step of the loop, this one is refitted only if the simpler one's
    refit is not accepted (the cheap first candidate; :func:`~.loop.run_loop`).
    """

    name: str
    meaning: str
    params: tuple[FitParam, ...] | Callable[[dict], tuple]
    interpret: Callable[[dict], str] | None = None
    check: Callable[[dict, dict, dict], str | None] | None = None
    compare: Callable[[dict, dict, dict], dict | None] | None = None
    penalty: Callable[[dict, dict], "object"] | None = None
    prepare: Callable[[object, object], str | None] | None = None
    physical_bounds: tuple = ()
    refines: str | None = None
    min_signature: float | None = None

    def fit_params(self, context: dict | None = None) -> tuple:
        """The :class:`FitParam` s (for a callable ``params``: in this fit context)."""
        return tuple(self.params(context or {}) if callable(self.params) else self.params)

    @property
    def param_names(self) -> list[str]:
        return [p.name for p in self.fit_params()]

    def keys(self) -> list[str]:
        """Flat parameter keys ``"effect.param"`` used in fit value dicts."""
        return [f"{self.name}.{p.name}" for p in self.fit_params()]

    def describe(self, values: dict) -> str:
        if self.interpret is None:
            return ", ".join(f"{k} = {v:.4g}" for k, v in values.items())
        try:
            return self.interpret(values)
        except Exception:  # wording must never break a report
            return ", ".join(f"{k} = {v:.4g}" for k, v in values.items())


# ----------------------------------------------------------------------------------------------
# wording helpers


def _regional(v):
    g = v.get("transverse_gradient", 0.0)
    a = v.get("axial_gradient", 0.0)
    parts = []
    if abs(g) > 1e-6:
        parts.append(
            f"contractility {1 - abs(g):.2f}× → {1 + abs(g):.2f}× of the mean across the width "
            f"({'bottom' if g > 0 else 'top'} row strongest; transverse gradient g = {g:+.3f})"
        )
    if abs(a) > 1e-6:
        parts.append(
            f"contractility {1 - abs(a):.2f}× → {1 + abs(a):.2f}× along the axis "
            f"({'right' if a > 0 else 'left'} end strongest; axial gradient = {a:+.3f})"
        )
    return "; ".join(parts) or "uniform contractility"


def _delay(v):
    s = v.get("slowness_ms_per_mm", 0.0)
    if abs(s) < 1e-9:
        return "synchronous activation"
    vel = 100.0 / abs(s)  # 10 ms/mm <=> 10 cm/s
    src = "left" if s > 0 else "right"
    return (
        f"activation wave from the {src} pillar, slowness {abs(s):.3g} ms/mm "
        f"(conduction velocity ≈ {vel:.3g} cm/s)"
    )


def _stiff(v):
    b = v.get("beta", 0.0)
    return f"passive strain stiffening β = {b:.3g} (stiffness × {math.exp(b * 0.1):.2f} at 10 % strain)"


def _visc(v):
    return f"element viscosity η = {v.get('eta_kPa_s', 0.0):.3g} kPa·s (Kelvin–Voigt dashpot in parallel with each spring)"


def _asym(v):
    r = v.get("stiffness_ratio_right_left", 1.0)
    return f"right pillar {r:.3g}× as stiff as the left one (k_R/k_L = {r:.3g})"


def _asym_compare(values: dict, sigma: dict, evidence: dict) -> dict | None:
    """The refitted model's pillar deflection ratio against the measured one.

    Under the tissue force the pillars deflect in proportion to their compliance (exactly so
    without drag: k_L δ_L = k_R δ_R), so the amplitude ratio δ_L/δ_R of the deflections is
    the direct measurement behind a stiffness ratio. A fitted ratio whose model deflects the
    pillars in a different proportion than measured (``model_deflection_ratio``, filled in by
    the refit from its prediction) absorbs displacement misfit against the force data.
    Significant: |ln r_model − ln r_meas| > 3·√(σ_meas² + 0.03²) + 0.05 (σ_meas: noise of the
    measured ratio in ln; 3 % and 5 %: pillar tracking's relative bias). ``reliable``: both
    pillars deflect ≥ 20 σ at peak.
    """
    r_e = evidence.get("deflection_ratio")
    r_m = evidence.get("model_deflection_ratio")
    if r_e is None or r_m is None or not (r_e > 0 and r_m > 0):
        return None
    s_stat = float(evidence.get("deflection_ratio_sigma_ln", 0.0))
    reliable = bool(evidence.get("deflection_snr_ok", True))
    key = "pillar_asymmetry.stiffness_ratio_right_left"
    rf, sf = float(values.get(key, 1.0)), float(sigma.get(key, 0.0) or 0.0)
    d = abs(math.log(r_m) - math.log(r_e))
    agrees = d <= 3.0 * math.hypot(s_stat, 0.03) + 0.05
    text = (f"measured deflection ratio δ_L/δ_R = {r_e:.3g} (× e^±{s_stat:.2g}, {'reliable' if reliable else 'NOT reliable'}), "
            f"the model with k_R/k_L = {rf:.3g} ± {sf:.2g} deflects them {r_m:.3g}: "
            + ("consistent" if agrees else "significantly different"))
    return {"agrees": agrees, "reliable": reliable, "text": text}


def _asym_check(values: dict, sigma: dict, evidence: dict) -> str | None:
    c = _asym_compare(values, sigma, evidence)
    if c is None or c["agrees"] or not c["reliable"]:
        return None
    return "the pillar deflections contradict it: " + c["text"]


def _drift(v):
    vy, vx = v.get("drift_y_um_s", 0.0), v.get("drift_x_um_s", 0.0)
    return f"rigid drift of the field of view (dy/dt, dx/dt) = ({vy:+.3g}, {vx:+.3g}) µm/s (not mechanical: stage or camera motion)"


def _fmt_pair(v, s) -> str:
    return f"({v[0]:+.3g} ± {s[0]:.2g}, {v[1]:+.3g} ± {s[1]:.2g})"


def _drift_compare(values: dict, sigma: dict, evidence: dict) -> dict | None:
    """The fitted drift against the static background's (both with 1-σ errors).

    Disagreement is significant when |v_fit − v_bg| > 3·√(σ_bg² + σ_fit²) + 0.05·|v_bg| + 0.01
    µm/s in either component (σ_bg: statistical and systematic; the relative term is the
    measurement's calibrated bias, ≤ 5 % on synthetic drifts with faint backgrounds,
    docs/closed_loop.md). ``reliable``: the background measurement's own flag (≥ 3 regions
    whose texture pins their shift). For a score test's linear estimate
    (``evidence["linear_estimate"]``) the tolerance grows by half the larger velocity.
    """
    vb = evidence.get("background_velocity_um_s")
    if vb is None:
        return None
    sb = [float(x) for x in (evidence.get("background_velocity_sigma_um_s") or [0.0, 0.0])]
    reliable = bool(evidence.get("background_reliable", True))
    keys = ("drift_y_um_s", "drift_x_um_s")
    vf = [float(values.get(f"rigid_drift.{k}", 0.0)) for k in keys]
    sf = [float(sigma.get(f"rigid_drift.{k}", 0.0) or 0.0) for k in keys]
    sf = [x if math.isfinite(x) else 0.0 for x in sf]
    tol = [3.0 * math.hypot(sb[i], sf[i]) + 0.05 * abs(float(vb[i])) + 0.01 for i in range(2)]
    if evidence.get("linear_estimate"):
        # a score test's linear estimate of one effect alone is biased by whatever else is
        # missing (another effect shares part of its signature): only a gross disagreement counts
        tol = [t + 0.5 * max(abs(vf[i]), abs(float(vb[i]))) for i, t in enumerate(tol)]
    agrees = all(abs(vf[i] - float(vb[i])) <= tol[i] for i in range(2))
    n = evidence.get("background_n_points", "?")
    text = (f"background drift {_fmt_pair(vb, sb)} µm/s ({n} regions, {'reliable' if reliable else 'NOT reliable'}), "
            f"fitted {_fmt_pair(vf, sf)} µm/s: " + ("consistent" if agrees else "significantly different"))
    return {"agrees": agrees, "reliable": reliable, "text": text}


def _drift_check(values: dict, sigma: dict, evidence: dict) -> str | None:
    """A fitted drift must show in the static background when that was measured reliably
    (:func:`_drift_compare`); an unreliable measurement vetoes nothing."""
    c = _drift_compare(values, sigma, evidence)
    if c is None or c["agrees"] or not c["reliable"]:
        return None
    return ("the static background contradicts it: " + c["text"]
            + "; the residual it absorbs is not a drift of the field of view")


def _anchors(v):
    lr, rr = v.get("left_ratio", 1.0), v.get("right_ratio", 1.0)
    return (f"anchors (tissue between the outermost particles and the pillars) {lr:.3g}× (left) and "
            f"{rr:.3g}× (right) as stiff as the tracked tissue")


def _anchor_act(v):
    a, b = v.get("left", 0.0), v.get("right", 0.0)
    return (f"active anchors: the tissue between the outermost particles and the pillars contracts with "
            f"{a:.3g}× (left) and {b:.3g}× (right) the tracked tissue's active tension")


def _lever(v):
    parts = []
    for side in ("left", "right"):
        h = v.get(side, 1.0)
        if h < 1.0 - 1e-6:
            parts.append(f"the tissue pulls on the {side} pillar at {h:.3g}× the height of its tracked top "
                         f"(tissue feels k/h³ = {1 / h**3:.3g}× the stiffness; the top deflects "
                         f"{(3 - h) / (2 * h):.3g}× as far as the attachment; force = k·δ of the top × {2 / (h * h * (3 - h)):.3g})")
    hl, hr = v.get("left", 1.0), v.get("right", 1.0)
    if len(parts) == 2:  # both below the top: a stiffer pair of pillars as well, which trades with E
        parts.append(f"h_R/h_L = {hr / hl:.3g} (the part the pillar deflections pin; the common height trades "
                     "with the tissue stiffness E, so it is relative to E)")
    return "; ".join(parts) or "tissue pulls at the pillar tops"


def _aniso(v):
    r = v.get("transverse_ratio", 1.0)
    return f"transverse/diagonal elements {r:.3g}× as stiff as axial ones (anisotropy ratio {r:.3g})"


def _strain_step(c):
    # a perturbation changing the passive force by ~10 % at the peak strain
    return 0.2 / max(float(c.get("peak_strain", 0.05)), 0.005)


def _eta_step(c):
    # Kelvin–Voigt time constant η/E ≈ 10 % of the twitch rise time
    return max(0.1 * float(c.get("rise_s", 0.06)) * float(c.get("E_kPa", 10.0)), 1e-6)


def _drift_step(c):
    # drift moving the tissue by ~5 % of its peak displacement over the recording
    return max(0.05 * float(c.get("peak_disp_um", 1.0)) / max(float(c.get("duration_s", 1.0)), 1e-3), 1e-4)


def _delay_step(c):
    # a lag of ~3 % of the rise time across the tissue length
    length_mm = max(float(c.get("length_um", 1000.0)) / 1000.0, 1e-3)
    return max(0.03 * 1000.0 * float(c.get("rise_s", 0.06)) / length_mm, 1e-3)


FIT_EFFECTS: dict[str, FitEffect] = {}


def register_effect(effect: FitEffect, replace: bool = False) -> FitEffect:
    """Add an effect to the fitting library (``replace=True`` to overwrite an entry)."""
    if effect.name in FIT_EFFECTS and not replace:
        raise InputError(f"effect {effect.name!r} is already in the fitting library; pass replace=True.")
    for p in effect.fit_params():
        if p.transform not in ("lin", "log"):
            raise InputError(f"effect {effect.name}.{p.name}: transform must be 'lin' or 'log'.")
    FIT_EFFECTS[effect.name] = effect
    return effect


for _e in (
    FitEffect(
        "regional_contractility",
        "Active tension differs between regions of the tissue (a linear gradient across the width "
        "and/or along the axis) instead of being uniform.",
        (
            FitParam("transverse_gradient", "lin", 0.05, -0.95, 0.95),
            FitParam("axial_gradient", "lin", 0.05, -0.95, 0.95),
        ),
        _regional,
    ),
    FitEffect(
        "activation_delay",
        "Activation is not synchronous: it propagates along the tissue axis as a wave, so "
        "regions contract with a phase lag.",
        (FitParam("slowness_ms_per_mm", "lin", _delay_step, -300.0, 300.0),),
        _delay,
    ),
    FitEffect(
        "strain_stiffening",
        "Passive elements stiffen with strain (exponential law) instead of being linear springs.",
        (FitParam("beta", "lin", _strain_step, 0.0, 500.0),),
        _stiff,
    ),
    FitEffect(
        "element_viscosity",
        "Tissue elements are viscoelastic (Kelvin–Voigt dashpot in each element), adding "
        "rate-dependent internal resistance beyond the node drag.",
        (FitParam("eta_kPa_s", "lin", _eta_step, 0.0, 1e4),),
        _visc,
    ),
    FitEffect(
        "pillar_asymmetry",
        "The two pillars have different stiffness (e.g. different height, diameter or attachment "
        "point), so they deflect by different amounts under the same tissue force.",
        (FitParam("stiffness_ratio_right_left", "log", 0.05, 0.1, 10.0),),
        _asym,
        _asym_check,
        compare=_asym_compare,
    ),
    FitEffect(
        "rigid_drift",
        "The whole field of view moves (stage or camera drift, or the whole device shifting): a "
        "uniform translation of tissue and pillars, not a mechanical effect.",
        (
            FitParam("drift_y_um_s", "lin", _drift_step, -1e3, 1e3),
            FitParam("drift_x_um_s", "lin", _drift_step, -1e3, 1e3),
        ),
        _drift,
        _drift_check,
        compare=_drift_compare,
    ),
    FitEffect(
        "anisotropy",
        "The tissue is anisotropic: elements across the width (vertical and diagonal) are "
        "stiffer or softer than those along the axis.",
        (FitParam("transverse_ratio", "log", 0.1, 0.02, 50.0),),
        _aniso,
    ),
    FitEffect(
        "anchor_stiffness",
        "The tissue anchoring the strip to each pillar (between the outermost particles and the "
        "pillar) is stiffer or softer than the tracked tissue, on each side separately, e.g. denser "
        "matrix wrapped around one pillar.",
        (FitParam("left_ratio", "log", 0.1, 0.02, 50.0), FitParam("right_ratio", "log", 0.1, 0.02, 50.0)),
        _anchors, min_signature=1.0,
    ),
    FitEffect(
        "anchor_activation",
        "The tissue anchoring the strip to each pillar contracts too (muscle up to the pillar), with "
        "its own activation on each side; the base model's anchors are passive.",
        (FitParam("left", "lin", 0.05, 0.0, 3.0), FitParam("right", "lin", 0.05, 0.0, 3.0)),
        _anchor_act, min_signature=1.0,
    ),
    FitEffect(
        "attachment_height",
        "The tissue pulls on a pillar below its tracked top (a lever): the tissue feels a stiffer "
        "pillar and the top deflects further than the point where the tissue pulls.",
        (FitParam("left", "lin", 0.02, 0.2, 1.0), FitParam("right", "lin", 0.02, 0.2, 1.0)),
        _lever, min_signature=1.0,
    ),

):
    register_effect(_e)


def _transverse(v):
    c, e = v.get("centre_ratio", 0.0), v.get("edge_ratio", 0.0)
    word = lambda r: "pushes the rows apart" if r > 0 else "pulls them together"  # noqa: E731
    return (f"active transverse stress {c:+.3g}× the axial active tension on the centre line ({word(c)}) and "
            f"{e:+.3g}× on the outermost rows' line ({word(e)}): the tissue "
            f"{'widens' if c + e > 0 else 'narrows'} actively as it contracts, beyond a passive lattice's Poisson effect")


# a widening beyond the passive lattice (issue 10 item 6, docs/model.md): linear in both ratios
register_effect(FitEffect(
    "transverse_expansion",
    "The contracting tissue widens (or narrows) actively across its axis: an active transverse stress "
    "synchronous with the twitch, strongest on the centre line or at the edges, e.g. cells that "
    "thicken as they shorten, or a 3-D tissue whose cross-section flattens seen in projection.",
    (
        FitParam("centre_ratio", "lin", 0.2, -4.0, 8.0),
        FitParam("edge_ratio", "lin", 0.2, -4.0, 8.0),
    ),
    _transverse,
))


# the spatial fields: layout and smoothness chosen per recording by spatial cross-validation
from .fields import FieldFit, describe_field  # noqa: E402

CONTRACTILITY_FIELD = FieldFit("contractility_field", "m", null=1.0, lower=0.0, upper=4.0, step=0.1,
                               taus=(1e-3, 3e-3, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0))
ACTIVATION_FIELD = FieldFit("activation_field", "t", null=0.0, lower=-100.0, upper=100.0,
                            step=lambda c: max(50.0 * float(c.get("rise_s", 0.06)), 0.5),  # 5 % of the rise, ms
                            taus=(0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0),
                            linear=(("xi",), "activation_delay"))
register_effect(FitEffect(
    "contractility_field",
    "Active tension varies over the tissue in a way a linear gradient cannot describe (a weak or "
    "strong region): multipliers on a coarse grid of control points, bilinear in between, their "
    "resolution and smoothness chosen by spatial cross-validation (held-out VP columns and rows).",
    CONTRACTILITY_FIELD.params,
    lambda v: describe_field(v, "m", "×", "contractility"),
    penalty=CONTRACTILITY_FIELD.penalty,
    prepare=CONTRACTILITY_FIELD.prepare,
    min_signature=CONTRACTILITY_FIELD.min_signature,
    physical_bounds=(0.0,),  # a region without active tension
    refines="regional_contractility",
))
register_effect(FitEffect(
    "activation_field",
    "Regions of the tissue activate earlier or later than others in a way one travelling wave "
    "cannot describe: activation delays on a coarse grid of control points, bilinear in between, "
    "their resolution and smoothness chosen by spatial cross-validation.",
    ACTIVATION_FIELD.params,
    lambda v: describe_field(v, "t", " ms", "activation delay"),
    penalty=ACTIVATION_FIELD.penalty,
    prepare=ACTIVATION_FIELD.prepare,
    min_signature=ACTIVATION_FIELD.min_signature,
    refines="activation_delay",
))


# ----------------------------------------------------------------------------------------------
# merging with the model's EFFECTS


@dataclasses.dataclass(frozen=True)
class ResolvedParam:
    """An effect parameter with everything filled in (physical units)."""

    effect: str
    name: str
    null: float
    lower: float
    upper: float
    transform: str
    step: float
    unit: str
    doc: str

    @property
    def key(self) -> str:
        return f"{self.effect}.{self.name}"

    @property
    def one_sided(self) -> bool:
        """True when the null value sits on a bound (the effect can only act one way)."""
        return self.direction != 0.0

    @property
    def direction(self) -> float:
        """+1 when the parameter can only grow from its null value, −1 when only shrink, 0 both."""
        if self.null <= self.lower:
            return 1.0
        if self.null >= self.upper:
            return -1.0
        return 0.0


def model_effect_specs() -> dict:
    """``core.model.EFFECTS`` (name → EffectSpec), or {} when the model package is absent."""
    try:
        from ..model import EFFECTS  # noqa: PLC0415
    except ImportError:
        return {}
    return dict(EFFECTS)


def _spec_value(spec, attr, default):
    v = getattr(spec, attr, None) if spec is not None else None
    if v is None and isinstance(spec, dict):
        v = spec.get(attr)
    return default if v is None else v


def resolve_effect(name: str, context: dict | None = None, model_specs: dict | None = None) -> list[ResolvedParam]:
    """Fit parameters of effect ``name`` with null, bounds and step filled in.

    Bounds are the library's fit bounds intersected with the model's ``ParamSpec`` bounds;
    the null value, unit and doc come from the model's spec when it has one.
    """
    if name not in FIT_EFFECTS:
        raise InputError(f"unknown effect {name!r}; known effects: {sorted(FIT_EFFECTS)}.")
    effect = FIT_EFFECTS[name]
    specs = model_effect_specs() if model_specs is None else model_specs
    espec = specs.get(name)
    pspecs = {}
    if espec is not None:
        pspecs = _spec_value(espec, "parameters", {}) or {}
    ctx = context or {}
    out = []
    for p in effect.fit_params(ctx):
        ps = pspecs.get(p.name)
        if ps is None and hasattr(espec, "param_spec"):  # layout-named parameters of a field effect
            ps = espec.param_spec(p.name)
        if espec is not None and ps is None:
            raise InputError(
                f"the fitting library's effect {name}.{p.name} is not a parameter of core.model.EFFECTS[{name!r}] "
                f"(model has {sorted(pspecs)})."
            )
        null = float(_spec_value(ps, "null", p.null if p.null is not None else (1.0 if p.transform == "log" else 0.0)))
        lo_m = _spec_value(ps, "lower", None)
        hi_m = _spec_value(ps, "upper", None)
        lo = max(x for x in (p.lower, lo_m, -math.inf) if x is not None)
        hi = min(x for x in (p.upper, hi_m, math.inf) if x is not None)
        if p.transform == "log":
            lo = max(lo, 1e-12)
        if not lo <= null <= hi:
            raise InputError(f"effect {name}.{p.name}: null value {null} outside the fit bounds [{lo}, {hi}].")
        out.append(ResolvedParam(
            effect=name, name=p.name, null=null, lower=float(lo), upper=float(hi), transform=p.transform,
            step=p.step_for(ctx), unit=str(_spec_value(ps, "unit", p.unit)), doc=str(_spec_value(ps, "doc", p.doc)),
        ))
    return out


def available_effects(model_specs: dict | None = None) -> list[str]:
    """Library effects the model can simulate (all library effects if the model lists none)."""
    specs = model_effect_specs() if model_specs is None else model_specs
    if not specs:
        return list(FIT_EFFECTS)
    return [n for n in FIT_EFFECTS if n in specs]
