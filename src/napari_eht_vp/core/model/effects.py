"""Physical effects that extend the base network model (the ``EFFECTS`` registry).

Each effect has scalar *fit parameters* (``EffectSpec.parameters``) with a **null value** at
which the effect is absent; ``simulate`` is smooth in every one of them, including at the null
value (no branch switches there), so least-squares fitters can differentiate through it.
Some effects also accept *generator-only extras* (``EffectSpec.extras``, e.g. a per-row scale
list) meant for synthetic ground truth, not for fitting.

Effects are given as ``ModelParams.effects = {name: {parameter: value}}``; parameters that are
left out take their null value. Unknown effect or parameter names raise :class:`InputError`
listing the valid ones; values outside ``[lower, upper]`` are refused.

Normalised element coordinates used below: ``ξ ∈ [−1, 1]`` along the axis (left end of the
tissue → right end) and ``η ∈ [−1, 1]`` across it (top row → bottom row, i.e. along
``perp_yx``), both from the rest positions of the element midpoints over the extent of the
tissue nodes.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from ..errors import InputError
from .network import CONNECTOR, DIAGONAL, HORIZONTAL, VERTICAL


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One parameter of an effect: null value (= effect absent), bounds, unit, meaning."""

    null: object
    lower: float | None = None
    upper: float | None = None
    unit: str = ""
    doc: str = ""


@dataclasses.dataclass(frozen=True)
class EffectSpec:
    """An effect: its name, physical meaning, scalar fit parameters and generator extras."""

    name: str
    description: str
    parameters: dict
    extras: dict = dataclasses.field(default_factory=dict)
    apply: Callable | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def null_values(self) -> dict:
        """{parameter: null value} of the scalar fit parameters."""
        return {k: p.null for k, p in self.parameters.items()}

    def bounds(self) -> tuple[list, list]:
        """(lower, upper) lists of the scalar parameters in ``parameters`` order."""
        return [p.lower for p in self.parameters.values()], [p.upper for p in self.parameters.values()]


@dataclasses.dataclass
class Setup:
    """Per-element material/activation arrays that effects modify before integration.

    ``E_scale`` multiplies Young's modulus, ``act_scale`` the active tension, ``delay_s`` shifts
    activation (s), ``beta`` is the strain-stiffening exponent, ``eta_kPa_s`` the Kelvin–Voigt
    viscosity per element, ``k_left``/``k_right`` the pillar stiffnesses (µN/µm) and
    ``drift_um_s`` a rigid translation velocity (y, x) µm/s of the whole field of view.
    """

    network: object
    xi: np.ndarray
    eta: np.ndarray
    mid_um: np.ndarray
    axial_um: np.ndarray
    axial_min: float
    axial_max: float
    E_scale: np.ndarray
    act_scale: np.ndarray
    delay_s: np.ndarray
    beta: float
    eta_kPa_s: np.ndarray
    k_left: float
    k_right: float
    drift_um_s: np.ndarray


# ------------------------------------------------------------------------------- effects
def _regional(s: Setup, v: dict):
    s.act_scale = s.act_scale * (1.0 + v["transverse_gradient"] * s.eta + v["axial_gradient"] * s.xi)
    if "row_scale" in v:
        rs = np.asarray(v["row_scale"], float)
        rank = s.network.element_rank
        f = np.ones_like(s.act_scale)
        ok = rank < rs.size
        f[ok] = rs[rank[ok]]
        s.act_scale = s.act_scale * f
    if "weak_region" in v:
        w = v["weak_region"]
        c = np.asarray(w["center_yx_um"], float).reshape(2)
        sig = float(w["sigma_um"])
        r2 = np.sum((s.mid_um - c) ** 2, axis=1)
        s.act_scale = s.act_scale * (1.0 - float(w["depth"]) * np.exp(-0.5 * r2 / sig**2))


def _delay(s: Setup, v: dict):
    has_vel = "velocity_cm_s" in v
    if has_vel and v["slowness_ms_per_mm"] != 0:
        raise InputError("activation_delay: give either slowness_ms_per_mm or velocity_cm_s (+ origin), not both.")
    if not has_vel:
        # linear in the slowness, centred on the tissue so the mean activation time is unchanged
        centre = 0.5 * (s.axial_min + s.axial_max)
        s.delay_s = s.delay_s + v["slowness_ms_per_mm"] * 1e-6 * (s.axial_um - centre)
        return
    vel_um_s = float(v["velocity_cm_s"]) * 1e4
    origin = v.get("origin", "left")
    if isinstance(origin, str):
        if origin == "left":
            dist = s.axial_um - s.axial_min
        elif origin == "right":
            dist = s.axial_max - s.axial_um
        else:
            raise InputError(f"activation_delay.origin must be 'left', 'right' or [y, x] (µm), got {origin!r}.")
    else:
        o = np.asarray(origin, float).reshape(2)
        dist = np.hypot(*(s.mid_um - o).T)
    s.delay_s = s.delay_s + np.clip(dist, 0.0, None) / vel_um_s


def _stiffening(s: Setup, v: dict):
    s.beta = s.beta + float(v["beta"])


def _viscosity(s: Setup, v: dict):
    s.eta_kPa_s = s.eta_kPa_s + float(v["eta_kPa_s"])


def _pillars(s: Setup, v: dict):
    s.k_right = s.k_right * float(v["stiffness_ratio_right_left"])


def _drift(s: Setup, v: dict):
    s.drift_um_s = s.drift_um_s + np.array([float(v["drift_y_um_s"]), float(v["drift_x_um_s"])])


def _anisotropy(s: Setup, v: dict):
    k = s.network.element_kind
    transverse = (k == VERTICAL) | (k == DIAGONAL)
    s.E_scale = np.where(transverse, s.E_scale * float(v["transverse_ratio"]), s.E_scale)


def _end_stiffness(s: Setup, v: dict):
    conn = s.network.element_kind == CONNECTOR
    s.E_scale = np.where(conn, s.E_scale * float(v["connector_ratio"]), s.E_scale)


def _active_ends(s: Setup, v: dict):
    conn = s.network.element_kind == CONNECTOR
    s.act_scale = np.where(conn, float(v["connector_activation"]), s.act_scale)


def _check_row_scale(value):
    a = np.asarray(value, float)
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise InputError("regional_contractility.row_scale must be a non-empty list of factors >= 0, top row first.")
    return [float(x) for x in a]


def _check_weak_region(value):
    if not isinstance(value, dict) or set(value) != {"center_yx_um", "sigma_um", "depth"}:
        raise InputError(
            "regional_contractility.weak_region must be {'center_yx_um': [y, x], 'sigma_um': s, 'depth': d} "
            "(µm, µm, fraction 0..1)."
        )
    c = np.asarray(value["center_yx_um"], float).reshape(-1)
    if c.size != 2 or not np.all(np.isfinite(c)):
        raise InputError("weak_region.center_yx_um must be [y, x] in µm.")
    if not float(value["sigma_um"]) > 0 or not 0 <= float(value["depth"]) <= 1:
        raise InputError("weak_region needs sigma_um > 0 and 0 <= depth <= 1.")
    return {"center_yx_um": c.tolist(), "sigma_um": float(value["sigma_um"]), "depth": float(value["depth"])}


def _check_velocity(value):
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise InputError("activation_delay.velocity_cm_s must be > 0 (cm/s).")
    return v


def _check_origin(value):
    if isinstance(value, str):
        if value not in ("left", "right"):
            raise InputError("activation_delay.origin must be 'left', 'right' or [y, x] (µm).")
        return value
    o = np.asarray(value, float).reshape(-1)
    if o.size != 2 or not np.all(np.isfinite(o)):
        raise InputError("activation_delay.origin must be 'left', 'right' or [y, x] (µm).")
    return o.tolist()


EFFECTS: dict[str, EffectSpec] = {
    "regional_contractility": EffectSpec(
        "regional_contractility",
        "Spatially varying contractility: the active tension of each Hill element is scaled by "
        "1 + g_t·η + g_a·ξ (η: top row −1 → bottom row +1; ξ: left end −1 → right end +1), e.g. "
        "from uneven cell density or maturation across the tissue.",
        {
            "transverse_gradient": ParamSpec(0.0, -1.0, 1.0, "1", "g_t: relative activation change from the tissue centre line to the bottom edge (top edge: −g_t)."),
            "axial_gradient": ParamSpec(0.0, -1.0, 1.0, "1", "g_a: relative activation change from the tissue centre to the right end (left end: −g_a)."),
        },
        extras={
            "row_scale": ParamSpec(None, unit="1", doc="per-row activation factors, top row first (rows beyond the list: 1)."),
            "weak_region": ParamSpec(None, unit="µm", doc="{center_yx_um, sigma_um, depth}: Gaussian loss of activation 1 − depth·exp(−r²/2σ²)."),
        },
        apply=_regional,
    ),
    "activation_delay": EffectSpec(
        "activation_delay",
        "Electrical conduction along the tissue: each Hill element is activated later by "
        "slowness × (axial position − tissue centre); > 0 = wave travelling from the left to the "
        "right pillar. 1 ms/mm ≙ 100 cm/s, 10 ms/mm ≙ 10 cm/s.",
        {"slowness_ms_per_mm": ParamSpec(0.0, -50.0, 50.0, "ms/mm", "signed inverse conduction velocity along the axis.")},
        extras={
            "velocity_cm_s": ParamSpec(None, unit="cm/s", doc="conduction velocity; delay = distance from origin / velocity."),
            "origin": ParamSpec("left", unit="", doc="'left' (left tissue end), 'right', or a point [y, x] µm (radial wave)."),
        },
        apply=_delay,
    ),
    "strain_stiffening": EffectSpec(
        "strain_stiffening",
        "Exponential (collagen-like) passive stiffening: passive tension E·A·(exp(β·ε) − 1)/β with "
        "strain ε = (L − L0)/L0 in every tissue element; β → 0 recovers the linear spring.",
        {"beta": ParamSpec(0.0, 0.0, 200.0, "1", "stiffening exponent β (tangent stiffness grows by e^(β·ε)).")},
        apply=_stiffening,
    ),
    "element_viscosity": EffectSpec(
        "element_viscosity",
        "Kelvin–Voigt viscosity of the tissue: a dashpot parallel to every element, tension "
        "η·A/L0·dL/dt; slows contraction and relaxation beyond the global drag.",
        {"eta_kPa_s": ParamSpec(0.0, 0.0, 100.0, "kPa·s", "tissue viscosity η.")},
        apply=_viscosity,
    ),
    "pillar_asymmetry": EffectSpec(
        "pillar_asymmetry",
        "Unequal pillars (casting, height, tissue attachment): right pillar stiffness = ratio × left.",
        {"stiffness_ratio_right_left": ParamSpec(1.0, 0.1, 10.0, "1", "k_right / k_left.")},
        apply=_pillars,
    ),
    "rigid_drift": EffectSpec(
        "rigid_drift",
        "Stage or dish drift: the whole field of view (tissue and pillars) translates at a constant "
        "velocity. Not mechanical: it changes positions, not pillar deflection or force.",
        {
            "drift_y_um_s": ParamSpec(0.0, -200.0, 200.0, "µm/s", "drift velocity along y."),
            "drift_x_um_s": ParamSpec(0.0, -200.0, 200.0, "µm/s", "drift velocity along x."),
        },
        apply=_drift,
    ),
    "anisotropy": EffectSpec(
        "anisotropy",
        "Aligned-fibre anisotropy: Young's modulus of the vertical and diagonal (transverse) elements "
        "is ratio × E, the axial elements keep E.",
        {"transverse_ratio": ParamSpec(1.0, 0.01, 10.0, "1", "E_transverse / E_axial.")},
        apply=_anisotropy,
    ),
    "end_stiffness": EffectSpec(
        "end_stiffness",
        "The tissue between the outermost virtual particles and the pillars (the anchors, often "
        "denser or wrapped around the pillar) is ratio × as stiff as the tracked tissue: the "
        "Young's modulus of the connector elements is ratio × E.",
        {"connector_ratio": ParamSpec(1.0, 0.01, 100.0, "1", "E_connector / E_tissue.")},
        apply=_end_stiffness,
    ),
    "active_ends": EffectSpec(
        "active_ends",
        "The tissue between the outermost virtual particles and the pillars contracts too: the "
        "connector elements carry an active tension of a × the tissue's twitch per cross-section "
        "(0 = passive anchors, the base model; 1 = as active as the tracked tissue). Matters "
        "when the VP grid covers only the middle of a tissue that is muscle up to the pillars.",
        {"connector_activation": ParamSpec(0.0, 0.0, 3.0, "1", "a: active tension of the connectors relative to the tissue.")},
        apply=_active_ends,
    ),
}

_EXTRA_CHECKS = {
    ("regional_contractility", "row_scale"): _check_row_scale,
    ("regional_contractility", "weak_region"): _check_weak_region,
    ("activation_delay", "velocity_cm_s"): _check_velocity,
    ("activation_delay", "origin"): _check_origin,
}


def validate_effects(effects: dict | None) -> dict:
    """Check effect and parameter names and values; fill missing scalar parameters with nulls.

    Returns a new ``{name: {parameter: value}}`` dict (JSON-serialisable).
    """
    if not effects:
        return {}
    if not isinstance(effects, dict):
        raise InputError("ModelParams.effects must be a dict {effect name: {parameter: value}}.")
    out = {}
    for name, values in effects.items():
        if name not in EFFECTS:
            raise InputError(f"Unknown effect {name!r}; valid effects are {sorted(EFFECTS)}.")
        spec = EFFECTS[name]
        values = {} if values is None else values
        if not isinstance(values, dict):
            raise InputError(f"Effect {name!r}: parameters must be a dict, got {type(values).__name__}.")
        valid = list(spec.parameters) + list(spec.extras)
        unknown = sorted(set(values) - set(valid))
        if unknown:
            raise InputError(f"Effect {name!r}: unknown parameter(s) {unknown}; valid parameters are {valid}.")
        clean = {}
        for p, ps in spec.parameters.items():
            v = values.get(p, ps.null)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"Effect {name!r}: {p} must be a number ({ps.unit}), got {v!r}.") from None
            if not np.isfinite(v):
                raise InputError(f"Effect {name!r}: {p} must be finite, got {v}.")
            if (ps.lower is not None and v < ps.lower) or (ps.upper is not None and v > ps.upper):
                raise InputError(f"Effect {name!r}: {p} = {v} is outside its range [{ps.lower}, {ps.upper}] {ps.unit}.")
            clean[p] = v
        for p in spec.extras:
            if p in values and values[p] is not None:
                clean[p] = _EXTRA_CHECKS[(name, p)](values[p])
        out[name] = clean
    return out


def make_setup(network, params) -> Setup:
    """Base per-element arrays from ``params`` (rows' activation scale), then every effect applied."""
    E = network.n_elements
    mid = network.element_midpoints_um()
    a_mid, p_mid = network.local_coordinates(mid)
    a_nodes, p_nodes = network.local_coordinates()
    amin, amax = float(a_nodes.min()), float(a_nodes.max())
    pmin, pmax = float(p_nodes.min()), float(p_nodes.max())
    xi = 2.0 * (a_mid - amin) / (amax - amin) - 1.0 if amax > amin else np.zeros(E)
    eta = 2.0 * (p_mid - pmin) / (pmax - pmin) - 1.0 if pmax > pmin else np.zeros(E)
    act = np.ones(E)
    if params.activation_scale_rows is not None:
        rs = np.asarray(params.activation_scale_rows, float)
        ok = network.element_rank < rs.size
        act[ok] = rs[network.element_rank[ok]]
    act[network.element_kind == CONNECTOR] = 0.0  # connectors are passive unless ``active_ends``
    eta_el = np.where(network.element_kind == HORIZONTAL, params.dashpot_eta_kPa_s, 0.0)
    s = Setup(
        network=network, xi=xi, eta=eta, mid_um=mid, axial_um=a_mid, axial_min=amin, axial_max=amax, E_scale=np.ones(E), act_scale=act,
        delay_s=np.zeros(E), beta=0.0, eta_kPa_s=eta_el, k_left=float(params.pillar_k_uN_per_um),
        k_right=params.pillar_k_right, drift_um_s=np.zeros(2),
    )
    for name, values in params.effects.items():
        EFFECTS[name].apply(s, values)
    return s


__all__ = ["EFFECTS", "EffectSpec", "ParamSpec", "validate_effects", "make_setup", "Setup",
           "HORIZONTAL", "VERTICAL", "DIAGONAL", "CONNECTOR"]
