"""Physical effects that extend the base network model (the ``EFFECTS`` registry).

Each effect has scalar *fit parameters* (``EffectSpec.parameters``) with a **null value** at
which the effect is absent; ``simulate`` is smooth in every one of them, including at the null
value (no branch switches there), so least-squares fitters can differentiate through it.
Some effects also accept *generator-only extras* (``EffectSpec.extras``, e.g. a per-row scale
list) meant for synthetic ground truth, not for fitting.

Effects are given as ``ModelParams.effects = {name: {parameter: value}}``; parameters that are
left out take their null value. Unknown effect or parameter names raise :class:`InputError`
listing the valid ones; values outside ``[lower, upper]`` are refused. *Field* effects
(``contractility_field``, ``activation_field``) have parameters named by their layout
(``m3x5_1_2``, see :mod:`.field`) instead of a fixed list; only the ones given are stored.
Effects are applied in the order of :data:`EFFECTS` (not the order of the dict), so the result
does not depend on how the dict was built.

Normalised element coordinates used below: ``ξ ∈ [−1, 1]`` along the axis (left end of the
tissue → right end) and ``η ∈ [−1, 1]`` across it (top row → bottom row, i.e. along
``perp_yx``), both from the rest positions of the element midpoints over the extent of the
tissue nodes.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable

import numpy as np

from ..errors import InputError
from . import field as _field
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
    #: for field effects: name -> ParamSpec (or None) of the layout-named parameters
    dynamic: Callable | None = dataclasses.field(default=None, repr=False, compare=False)

    @property
    def null_values(self) -> dict:
        """{parameter: null value} of the scalar fit parameters (field effects: {})."""
        return {k: p.null for k, p in self.parameters.items()}

    def param_spec(self, name: str) -> ParamSpec | None:
        """The :class:`ParamSpec` of parameter ``name`` (listed or layout-named), or None."""
        ps = self.parameters.get(name)
        if ps is None and self.dynamic is not None:
            ps = self.dynamic(name)
        return ps

    def bounds(self) -> tuple[list, list]:
        """(lower, upper) lists of the scalar parameters in ``parameters`` order."""
        return [p.lower for p in self.parameters.values()], [p.upper for p in self.parameters.values()]


@dataclasses.dataclass
class Setup:
    """Per-element material/activation arrays that effects modify before integration.

    ``E_scale`` multiplies Young's modulus, ``act_scale`` the active tension, ``delay_s`` shifts
    activation (s), ``beta`` is the strain-stiffening exponent, ``eta_kPa_s`` the Kelvin–Voigt
    viscosity per element, ``k_left``/``k_right`` the pillar stiffnesses (µN/µm) for a load at
    the tracked pillar top, ``attach_height`` (left, right) the height at which the tissue pulls
    on each pillar relative to that top (1 = at the top; see ``attachment_height``) and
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
    attach_height: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(2))
    #: (E,) active multiplier of the vertical (transverse) elements, or None: they are passive.
    #: Their active force is T_a(t − delay)·A·transverse_act (same sign convention as the Hill
    #: elements: > 0 pulls the two rows together, < 0 pushes them apart); see transverse_expansion.
    transverse_act: np.ndarray | None = None

    def connector_side(self) -> np.ndarray:
        """(E,) 0 for connectors to the left pillar, 1 to the right one, −1 for tissue elements."""
        n = self.network.n_nodes
        side = np.full(self.network.n_elements, -1)
        conn = self.network.element_kind == CONNECTOR
        side[conn] = np.where(self.network.element_j[conn] == n, 0, 1)
        return side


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
        raise InputError("activation_delay: give either slowness_ms_per_mm or velocity_cm_s (+ origin), not both.",
                         param=(_param("activation_delay", "slowness_ms_per_mm"),
                                _param("activation_delay", "velocity_cm_s")))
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
            raise InputError(f"activation_delay.origin must be 'left', 'right' or [y, x] (µm), got {origin!r}.",
                             param=_param("activation_delay", "origin"))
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
    s.act_scale = np.where(conn, s.act_scale + float(v["connector_activation"]), s.act_scale)


def _field_product(s: Setup, v: dict, prefix: str, null: float, combine):
    """Every layout named in ``v`` evaluated at the element midpoints, combined with ``combine``."""
    out = None
    for (R, C), table in _field.layout_values(v, prefix, null).items():
        f = _interpolation(s, R, C) @ table.ravel()
        out = f if out is None else combine(out, f)
    if "grid" in v:
        g = np.asarray(v["grid"], float)
        f = _interpolation(s, *g.shape) @ g.ravel()
        out = f if out is None else combine(out, f)
    return out


def _interpolation(s: Setup, rows: int, cols: int) -> np.ndarray:
    """field.interpolation_matrix at the elements' (ξ, η) of ``s`` (memoised, read-only)."""
    xi, eta = np.ascontiguousarray(s.xi, float), np.ascontiguousarray(s.eta, float)
    return _interpolation_of(xi.tobytes(), eta.tobytes(), int(rows), int(cols))


@functools.lru_cache(maxsize=32)
def _interpolation_of(xi: bytes, eta: bytes, rows: int, cols: int) -> np.ndarray:
    """interpolation_matrix of the float64 coordinates in ``xi``/``eta`` (keyed by their bytes and the layout)."""
    W = _field.interpolation_matrix(np.frombuffer(xi), np.frombuffer(eta), rows, cols)
    W.setflags(write=False)
    return W


def _contractility_field(s: Setup, v: dict):
    f = _field_product(s, v, "m", 1.0, np.multiply)
    if f is not None:  # tissue elements only: the anchors' activation is anchor_activation's
        s.act_scale = np.where(s.network.element_kind == CONNECTOR, s.act_scale, s.act_scale * f)


def _activation_field(s: Setup, v: dict):
    f = _field_product(s, v, "t", 0.0, np.add)
    if f is not None:  # ms; connectors take the value at the tissue end next to them
        s.delay_s = s.delay_s + 1e-3 * f


def _anchor_stiffness(s: Setup, v: dict):
    side = s.connector_side()
    ratio = np.where(side == 0, float(v["left_ratio"]), np.where(side == 1, float(v["right_ratio"]), 1.0))
    s.E_scale = s.E_scale * ratio


def _anchor_activation(s: Setup, v: dict):
    side = s.connector_side()
    s.act_scale = s.act_scale + np.where(side == 0, float(v["left"]), np.where(side == 1, float(v["right"]), 0.0))


def _attachment(s: Setup, v: dict):
    s.attach_height = s.attach_height * np.array([float(v["left"]), float(v["right"])])


def _transverse_expansion(s: Setup, v: dict):
    vert = s.network.element_kind == VERTICAL
    if not vert.any():
        return
    # a continuous profile over the tissue's width (η = ±1 on the outermost rows), sampled at the
    # elements' midpoints: the same field at any grid resolution
    ratio = float(v["edge_ratio"]) + (float(v["centre_ratio"]) - float(v["edge_ratio"])) * (1.0 - s.eta**2)
    # follows the local activation (regional/field multipliers already applied): expansion pushes
    prev = s.transverse_act if s.transverse_act is not None else np.zeros_like(s.act_scale)
    s.transverse_act = np.where(vert, prev - ratio * s.act_scale, prev)


def _field_param(prefix: str, null: float, lower: float, upper: float, unit: str, what: str):
    @functools.lru_cache(maxsize=4096)  # a pure function of the name (ParamSpec is frozen)
    def spec(name):
        parsed = _field.parse_field_key(name, prefix)
        if parsed is None:
            return None
        R, C, i, j = parsed
        return ParamSpec(null, lower, upper, unit, f"{what} at control point (row {i}, column {j}) of a {R} × {C} layout.")

    return spec


def _check_grid(value):
    g = np.asarray(value, float)
    if g.ndim == 1:
        g = g[:, None]
    if (g.ndim != 2 or g.size == 0 or g.shape[0] > _field.MAX_ROWS or g.shape[1] > _field.MAX_COLS
            or not np.all(np.isfinite(g))):
        raise InputError(f"field grid must be a table [rows][cols] of finite numbers (≤ {_field.MAX_ROWS} rows, "
                         f"≤ {_field.MAX_COLS} columns), top row first, left column first.")
    return g.tolist()


def _check_multiplier_grid(value):
    g = _check_grid(value)
    if np.any(np.asarray(g) < 0):
        raise InputError("contractility_field.grid: multipliers must be >= 0.")
    return g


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
    "contractility_field": EffectSpec(
        "contractility_field",
        "A spatial field of active-tension multipliers: bilinear between the control points of an "
        "R × C layout over the tissue (rows across, columns along the axis; core/model/field.py); "
        "parameter m{R}x{C}_{i}_{j} is the multiplier at control point (i, j). A weak or strong "
        "region of any shape at the layout's resolution; R = number of VP rows, C = 1 gives the "
        "per-row pattern of activation_scale_rows. Connectors keep their own activation.",
        {},
        extras={"grid": ParamSpec(None, unit="1", doc="multipliers as a table [rows][cols] (top row, left column first).")},
        apply=_contractility_field,
        dynamic=_field_param("m", 1.0, 0.0, 5.0, "1", "active-tension multiplier"),
    ),
    "activation_field": EffectSpec(
        "activation_field",
        "A spatial field of activation times: each Hill element is activated later by the field's "
        "value (ms, bilinear between the control points of an R × C layout; parameter "
        "t{R}x{C}_{i}_{j}); regions that activate early or late without a travelling wave.",
        {},
        extras={"grid": ParamSpec(None, unit="ms", doc="delays as a table [rows][cols] (top row, left column first).")},
        apply=_activation_field,
        dynamic=_field_param("t", 0.0, -200.0, 200.0, "ms", "activation delay"),
    ),
    "anchor_stiffness": EffectSpec(
        "anchor_stiffness",
        "Per-side anchors: the tissue between the outermost virtual particles and the left / right "
        "pillar (the connectors of that side) is ratio × as stiff as the tracked tissue.",
        {
            "left_ratio": ParamSpec(1.0, 0.01, 100.0, "1", "E of the left connectors / E of the tissue."),
            "right_ratio": ParamSpec(1.0, 0.01, 100.0, "1", "E of the right connectors / E of the tissue."),
        },
        apply=_anchor_stiffness,
    ),
    "anchor_activation": EffectSpec(
        "anchor_activation",
        "Per-side active anchors: the connectors between the outermost virtual particles and the "
        "left / right pillar carry a × the tissue's active tension per cross-section (0 = passive, "
        "the base model; 1 = as active as the tracked tissue).",
        {
            "left": ParamSpec(0.0, 0.0, 3.0, "1", "activation of the left anchor relative to the tissue."),
            "right": ParamSpec(0.0, 0.0, 3.0, "1", "activation of the right anchor relative to the tissue."),
        },
        apply=_anchor_activation,
    ),
    "attachment_height": EffectSpec(
        "attachment_height",
        "The tissue pulls on each pillar at a height h × the height of the tracked pillar top (a "
        "cantilever: 1 = at the top, the base model). The tissue then feels a stiffer pillar, "
        "k/h³, while the tracked top deflects (3 − h)/(2h) × as far as the attachment point "
        "(Euler–Bernoulli cantilever under a point load), so the force k·δ_top reported from the "
        "top underestimates the tissue force by h²(3 − h)/2.",
        {
            "left": ParamSpec(1.0, 0.2, 1.0, "1", "attachment height on the left pillar / height of its tracked top."),
            "right": ParamSpec(1.0, 0.2, 1.0, "1", "attachment height on the right pillar / height of its tracked top."),
        },
        apply=_attachment,
    ),
    "transverse_expansion": EffectSpec(
        "transverse_expansion",
        "The contracting tissue widens actively: its vertical (transverse) elements carry an active "
        "stress r(η)·T_a that pushes neighbouring rows apart, r = edge + (centre − edge)·(1 − η²) "
        "across the width (η = ±1 on the outermost rows, 0 on the centre line; sampled at each "
        "element's midpoint), with the "
        "local activation (regional and field multipliers, activation time) of the tissue there. "
        "Stands for cells that thicken and splay as they shorten and, in a 2-D projection, for a 3-D "
        "tissue whose cross-section flattens as it contracts (docs/model.md): a widening beyond what "
        "a passive lattice can give (apparent Poisson ratio > 1).",
        {
            "centre_ratio": ParamSpec(0.0, -4.0, 8.0, "1", "transverse active stress on the centre line / axial active tension (> 0: expansion)."),
            "edge_ratio": ParamSpec(0.0, -4.0, 8.0, "1", "transverse active stress on the outermost rows' line / axial active tension (> 0: expansion)."),
        },
        apply=_transverse_expansion,
    ),
}

_EXTRA_CHECKS = {
    ("regional_contractility", "row_scale"): _check_row_scale,
    ("regional_contractility", "weak_region"): _check_weak_region,
    ("activation_delay", "velocity_cm_s"): _check_velocity,
    ("activation_delay", "origin"): _check_origin,
    ("contractility_field", "grid"): _check_multiplier_grid,
    ("activation_field", "grid"): _check_grid,
}


def _param(*names: str) -> str:
    """The ``param`` of an effect entry: ``"model.effects"``, ``"model.effects.<effect>"`` or
    ``"model.effects.<effect>.<parameter>"`` (ModelParams.effects; the CLI's --params, the GUI's 3. Model)."""
    return ".".join(("model", "effects") + names)


_SCHEMAS: dict = {}


def _schema(spec: EffectSpec, names: tuple) -> tuple[list, list]:
    """(unknown parameter names, [(scalar parameter, ParamSpec)] in validation order) of effect
    ``spec`` given with the parameter ``names`` (in the given order); memoised per (effect, names),
    the entry kept only while it belongs to that very EffectSpec object."""
    key = (spec.name, names)
    hit = _SCHEMAS.get(key)
    if hit is not None and hit[0] is spec:
        return hit[1], hit[2]
    valid = set(spec.parameters) | set(spec.extras)
    unknown = sorted(p for p in set(names) - valid if spec.param_spec(p) is None)
    scalars = list(spec.parameters.items())
    scalars += [(p, spec.param_spec(p)) for p in names if p not in spec.parameters and p not in spec.extras]
    if len(_SCHEMAS) >= 4096:
        _SCHEMAS.clear()
    _SCHEMAS[key] = (spec, unknown, scalars)
    return unknown, scalars


def validate_effects(effects: dict | None) -> dict:
    """Check effect and parameter names and values; fill missing scalar parameters with nulls.

    Returns a new ``{name: {parameter: value}}`` dict (JSON-serialisable).
    """
    if not effects:
        return {}
    if not isinstance(effects, dict):
        raise InputError("ModelParams.effects must be a dict {effect name: {parameter: value}}.", param=_param())
    out = {}
    for name, values in effects.items():
        if name not in EFFECTS:
            raise InputError(f"Unknown effect {name!r}; valid effects are {sorted(EFFECTS)}.", param=_param(name))
        spec = EFFECTS[name]
        values = {} if values is None else values
        if not isinstance(values, dict):
            raise InputError(f"Effect {name!r}: parameters must be a dict, got {type(values).__name__}.",
                             param=_param(name))
        unknown, scalars = _schema(spec, tuple(values))
        if unknown:
            valid = list(spec.parameters) + list(spec.extras)
            if spec.dynamic is not None:
                valid = valid + ["m3x5_0_0-style layout names (see core/model/field.py)"]
            raise InputError(f"Effect {name!r}: unknown parameter(s) {unknown}; valid parameters are {valid}.",
                             param=tuple(_param(name, u) for u in unknown) if len(unknown) > 1 else _param(name, unknown[0]))
        clean = {}
        for p, ps in scalars:
            v = values.get(p, ps.null)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"Effect {name!r}: {p} must be a number ({ps.unit}), got {v!r}.",
                                 param=_param(name, p)) from None
            if not math.isfinite(v):
                raise InputError(f"Effect {name!r}: {p} must be finite, got {v}.", param=_param(name, p))
            if (ps.lower is not None and v < ps.lower) or (ps.upper is not None and v > ps.upper):
                raise InputError(f"Effect {name!r}: {p} = {v} is outside its range [{ps.lower}, {ps.upper}] {ps.unit}.",
                                 param=_param(name, p))
            clean[p] = v
        for p in spec.extras:
            if p in values and values[p] is not None:
                try:
                    clean[p] = _EXTRA_CHECKS[(name, p)](values[p])
                except (TypeError, ValueError) as exc:  # InputError included: the check knows no entry name
                    raise InputError(f"Effect {name!r}: {exc}" if isinstance(exc, InputError) else
                                     f"Effect {name!r}: {p} is not valid ({exc}).", param=_param(name, p)) from exc
        out[name] = clean
    return out


def _element_coordinates(network) -> tuple:
    """(midpoints (E, 2) µm, their axial coordinate (E,) µm, the nodes' axial min and max µm, ξ (E,),
    η (E,)) of the network at rest; read-only arrays, memoised on the network keyed by the node
    positions, pillar positions, axis and element end nodes they are computed from."""
    arrays = (network.positions_um, network.pillar_left_um, network.pillar_right_um, network.axis_yx,
              network.element_i, network.element_j)
    key = ("element_coordinates",) + tuple((np.asarray(a).dtype.str, np.shape(a), np.asarray(a).tobytes())
                                           for a in arrays)
    cache = network.__dict__.setdefault("_cache", {})
    hit = cache.get("element_coordinates")
    if hit is not None and hit[0] == key:
        return hit[1]
    E = network.n_elements
    mid = network.element_midpoints_um()
    a_mid, p_mid = network.local_coordinates(mid)
    a_nodes, p_nodes = network.local_coordinates()
    amin, amax = float(a_nodes.min()), float(a_nodes.max())
    pmin, pmax = float(p_nodes.min()), float(p_nodes.max())
    xi = 2.0 * (a_mid - amin) / (amax - amin) - 1.0 if amax > amin else np.zeros(E)
    eta = 2.0 * (p_mid - pmin) / (pmax - pmin) - 1.0 if pmax > pmin else np.zeros(E)
    for a in (mid, a_mid, xi, eta):
        a.setflags(write=False)
    out = (mid, a_mid, amin, amax, xi, eta)
    cache["element_coordinates"] = (key, out)
    return out


def make_setup(network, params) -> Setup:
    """Base per-element arrays from ``params`` (rows' activation scale), then every effect applied."""
    E = network.n_elements
    mid, a_mid, amin, amax, xi, eta = _element_coordinates(network)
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
    for name in EFFECTS:  # registry order: the result does not depend on the dict's order
        if name in params.effects:
            EFFECTS[name].apply(s, params.effects[name])
    return s


__all__ = ["EFFECTS", "EffectSpec", "ParamSpec", "validate_effects", "make_setup", "Setup",
           "HORIZONTAL", "VERTICAL", "DIAGONAL", "CONNECTOR"]
