"""Parameters of the mechanical model (one serialisable :class:`ModelParams`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..errors import InputError
from ..params import Params, ui
from ..twitch import HillTwitch, TraceTwitch

INTEGRATORS = ("implicit", "explicit")


def twitch_from_dict(data) -> Any:
    """HillTwitch, TraceTwitch or HimcesTwitch from its ``to_dict()`` (TraceTwitch is recognised
    by ``time_s``, HimcesTwitch by ``"source": "himces"``)."""
    if data is None:
        return HillTwitch()
    if not isinstance(data, dict):
        return data  # any object with tension_kPa(t_s, delay_s=...)
    if "time_s" in data or "tension_kPa_values" in data:
        return TraceTwitch.from_dict(data)
    if data.get("source") == "himces":
        from ..himces.source import HimcesTwitch

        return HimcesTwitch.from_dict(data)
    return HillTwitch.from_dict(data)


@dataclasses.dataclass
class ModelParams(Params):
    """Material, pillar, drag, activation and integrator settings of the spring network.

    Attributes
    ----------
    E_kPa : Young's modulus of the tissue (kPa = 1e-3 µN/µm²); spring constant k = E·A/L0.
    thickness_um : tissue thickness (µm); cross-section A = thickness × tributary width.
    gamma_uN_s_per_um : global drag per node γ (µN·s/µm); inertia is neglected, v = F/γ. It
        sets the network's relaxation times (γ / stiffness eigenvalue): larger γ, the pillar
        force lags the twitch more and peaks lower than quasi-statically (the default's lag and
        peak ratio on a 5 × 20, 1 mm strip: docs/model.md, benchmarks/bench_drag_lag.py).
    gamma_pillar_uN_s_per_um : drag of the two pillar nodes (µN·s/µm); None = ``gamma``.
    pillar_k_uN_per_um : stiffness of the left pillar (µN/µm), deflection δ gives F = k·δ.
    pillar_k_right_uN_per_um : stiffness of the right pillar (µN/µm); None = same as left.
    twitch : active-tension source: :class:`HillTwitch` (default), :class:`TraceTwitch`,
        :class:`~napari_eht_vp.core.himces.HimcesTwitch` (hiMCES cell model), or any
        object with ``tension_kPa(t_s, delay_s=...)`` (such objects are not serialisable).
    activation_scale_rows : activation factor per grid row, top row first (e.g. the study's
        ``[0.8, 0.9]``: 80 % in the top row, 90 % in the second, 100 % below); None = all 1.
    dashpot_eta_kPa_s : viscosity of the dashpot parallel to the Hill element in the horizontal
        elements (kPa·s), c = η·A/L0; 0 = off (the study used the global drag instead).
    integrator : "implicit" (default; BDF2 or backward Euler with Newton iterations, stable for
        any γ and Δt) or "explicit" (forward Euler as in the study; refused above its stable Δt).
    implicit_order : 2 = BDF2 (second order, A-stable, default), 1 = backward Euler.
    dt_s : internal time step (s); None = automatic (implicit: ≤ ``max_dt_s`` and an integer
        fraction of the output interval; explicit: half the stable limit).
    max_dt_s : largest automatic implicit step (s).
    rtol : optional error control for the implicit integrator (with ``dt_s=None``): the step is
        halved from ``max_dt_s`` until the Richardson estimate of the error of the node
        displacements is below ``rtol`` × their maximum. Meant for one-off simulations; leave it
        None when fitting (a change in the chosen step would make the output jump).
    effects : extra physical effects, ``{name: {parameter: value}}`` (see ``EFFECTS``).
    """

    param_prefix = "model"

    E_kPa: float = ui(10.0, label="tissue stiffness E (Young's modulus)", unit="kPa", min=1e-4, max=1e7,
                      help="How stiff the tissue is. hiPSC-CM tissues: about 2–16 kPa.")
    thickness_um: float = ui(100.0, label="tissue thickness", unit="µm", min=1e-3, max=1e5,
                             help="Thickness along the optical axis; with the particle spacing it sets each "
                                  "element's cross-section.")
    gamma_uN_s_per_um: float = ui(0.002, label="drag per particle", unit="µN·s/µm", min=1e-12, max=1e6,
                                  advanced=True, help="Viscous drag that slows the tissue's motion (no inertia). "
                                                      "Larger = the tissue lags the tension more.")
    gamma_pillar_uN_s_per_um: float | None = ui(None, label="drag of the pillars", unit="µN·s/µm", min=1e-12,
                                                max=1e6, none="same as the tissue", advanced=True,
                                                help="Drag of the two pillar nodes.")
    pillar_k_uN_per_um: float = ui(1.0, label="pillar stiffness", unit="µN/µm", min=1e-6, max=1e6,
                                   help="Bending stiffness of the (left) pillar: force = stiffness × deflection. "
                                        "Filled in from the tracked run.")
    pillar_k_right_uN_per_um: float | None = ui(None, label="right pillar stiffness", unit="µN/µm", min=1e-6,
                                                max=1e6, none="same as left", advanced=True,
                                                help="Only when the two pillars differ.")
    twitch: Any = ui(label="active tension (twitch)", default_factory=HillTwitch,
                     help="The contractile tension of each beat: its peak, rate, start and shape.")
    activation_scale_rows: list | None = ui(None, label="activation per row", none="all 1", advanced=True,
                                            help="Activation factor of each particle row, top row first "
                                                 "(e.g. [0.8, 0.9]).")
    dashpot_eta_kPa_s: float = ui(0.0, label="element viscosity", unit="kPa·s", min=0, max=1e6, advanced=True,
                                  help="Viscosity parallel to the contractile elements (0 = none).")
    integrator: str = ui("implicit", label="integrator", choices=INTEGRATORS, advanced=True,
                         help="implicit: stable for any step (default); explicit: forward Euler as in the study.")
    implicit_order: int = ui(2, label="implicit order", choices=(2, 1), advanced=True,
                             help="2 = BDF2 (default), 1 = backward Euler.")
    dt_s: float | None = ui(None, label="time step", unit="s", min=1e-7, max=10, none="automatic", advanced=True,
                            help="Internal time step of the simulation.")
    max_dt_s: float = ui(0.005, label="largest automatic time step", unit="s", min=1e-7, max=10, advanced=True,
                         help="Upper limit of the automatic implicit time step.")
    rtol: float | None = ui(None, label="error tolerance", min=1e-9, max=1, none="off", advanced=True,
                            help="Optional step-size control for one-off simulations; leave off when fitting.")
    effects: dict = ui(label="physical effects", default_factory=dict, advanced=True,
                       help="Extra physical effects, {name: {parameter: value}} (see EFFECTS).")

    def __post_init__(self):
        self.twitch = twitch_from_dict(self.twitch)
        if not hasattr(self.twitch, "tension_kPa"):
            raise InputError("ModelParams.twitch must have a tension_kPa(t_s, delay_s=...) method.",
                             param=self.param_of("twitch"))
        for name in ("E_kPa", "thickness_um", "gamma_uN_s_per_um", "pillar_k_uN_per_um", "max_dt_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > 0):
                raise InputError(f"ModelParams.{name} must be a positive number, got {v!r}.", param=self.param_of(name))
        for name in ("gamma_pillar_uN_s_per_um", "pillar_k_right_uN_per_um", "dt_s", "rtol"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v > 0):
                raise InputError(f"ModelParams.{name} must be a positive number or null, got {v!r}.",
                                 param=self.param_of(name))
        if not (np.isfinite(self.dashpot_eta_kPa_s) and self.dashpot_eta_kPa_s >= 0):
            raise InputError("ModelParams.dashpot_eta_kPa_s must be >= 0 (0 = no dashpot).",
                             param=self.param_of("dashpot_eta_kPa_s"))
        if self.integrator not in INTEGRATORS:
            raise InputError(f"ModelParams.integrator must be one of {list(INTEGRATORS)}, got {self.integrator!r}.",
                             param=self.param_of("integrator"))
        if self.implicit_order not in (1, 2):
            raise InputError("ModelParams.implicit_order must be 1 (backward Euler) or 2 (BDF2).",
                             param=self.param_of("implicit_order"))
        if self.activation_scale_rows is not None:
            s = np.asarray(self.activation_scale_rows, float)
            if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < 0):
                raise InputError("ModelParams.activation_scale_rows must be a list of factors >= 0, top row first.",
                                 param=self.param_of("activation_scale_rows"))
            self.activation_scale_rows = [float(v) for v in s]
        if self.effects is None:
            self.effects = {}
        from .effects import validate_effects

        try:
            self.effects = validate_effects(self.effects)
        except InputError as exc:
            if exc.param is None:
                exc.param = self.param_of("effects")
            raise

    # -- derived ------------------------------------------------------------------------------
    @property
    def gamma_pillar(self) -> float:
        return float(self.gamma_uN_s_per_um if self.gamma_pillar_uN_s_per_um is None else self.gamma_pillar_uN_s_per_um)

    @property
    def pillar_k_right(self) -> float:
        """Right pillar stiffness before effects (µN/µm)."""
        return float(self.pillar_k_uN_per_um if self.pillar_k_right_uN_per_um is None else self.pillar_k_right_uN_per_um)

    def with_effect(self, name: str, **values) -> "ModelParams":
        """Copy with effect ``name`` added (or its parameters updated)."""
        eff = {k: dict(v) for k, v in self.effects.items()}
        eff.setdefault(name, {}).update(values)
        return self.replace(effects=eff)

    def without_effect(self, name: str) -> "ModelParams":
        eff = {k: dict(v) for k, v in self.effects.items() if k != name}
        return self.replace(effects=eff)

    def to_dict(self) -> dict:
        d = super().to_dict()
        if not isinstance(d.get("twitch"), dict):
            d["twitch"] = {"unserialisable": type(self.twitch).__name__}
        return d

    @classmethod
    def from_dict(cls, data) -> "ModelParams":
        if isinstance(data, dict) and isinstance(data.get("twitch"), dict) and "unserialisable" in data["twitch"]:
            raise InputError(
                f"ModelParams: the twitch source {data['twitch']['unserialisable']} was not saved; "
                "use a HillTwitch or a TraceTwitch (CSV) to make the parameters reproducible.",
                param=cls.param_of("twitch"),
            )
        return super().from_dict(data)
