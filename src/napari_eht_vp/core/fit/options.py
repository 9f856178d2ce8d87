"""Options of the fit and of the diagnosis: validated, serialisable :class:`~..params.Params`.

Kept free of numerical imports so that the session file and the GUI can use them cheaply.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from ..errors import InputError
from ..params import Params, ui

__all__ = ["FitOptions", "DiagnoseOptions"]


# The checks take the options object: a refusal carries ``param=obj.param_of(name)``
# ("fit.max_nfev", "diagnose.max_nfev"), so that a front end points at the right form's field.

def _int_at_least(obj: Params, name: str, minimum: int = 1, allow_none: bool = False) -> None:
    v = getattr(obj, name)
    if v is None and allow_none:
        return
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        also = " or None (all)" if allow_none else ""
        raise InputError(f"{name} must be an integer ≥ {minimum}{also}, got {v!r}.", param=obj.param_of(name))


def _positive(obj: Params, name: str, allow_none: bool = False) -> None:
    v = getattr(obj, name)
    if v is None and allow_none:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0:
        raise InputError(f"{name} must be a positive number, got {v!r}.", param=obj.param_of(name))


def _in_range(obj: Params, name: str, lo: float = 0.0, hi: float = 1.0) -> None:
    v = getattr(obj, name)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
        raise InputError(f"{name} must be a number in [{lo:g}, {hi:g}], got {v!r}.", param=obj.param_of(name))


def _boolean(obj: Params, name: str) -> None:
    v = getattr(obj, name)
    if not isinstance(v, bool):
        raise InputError(f"{name} must be true or false, got {v!r}.", param=obj.param_of(name))


@dataclasses.dataclass
class FitOptions(Params):
    """Options of the base fit (and the loop's refits).

    max_rows / max_cols : subsample the VP grid to at most this many rows / columns (every k-th,
        so the kept ones stay evenly spaced); None = all.
    heldout : "auto" | "none" | fraction in (0, 0.9) (see :func:`~.problem.split_frames`).
    fit_hill : also fit the Hill exponents of rise and decay.
    max_nfev : trust-region iterations per fit.
    E_kPa : prior value of the tissue's Young's modulus (kPa), e.g. from tension–strain data
        (``eht-vp fit/loop --E-kPa``); None = the geometric mean of the plausible range. E starts
        there, and E is *held* there (not reported as fitted) when the data cannot separate it
        from the active tension (see ``max_E_sigma``) or when no pillar stiffness is known.
    E_min_kPa / E_max_kPa : plausible range of E (kPa); a fitted E is confined to it, and an E
        that runs to its edge is held at the prior instead (hiPSC-CM tissues: 2–16 kPa reported;
        default range 1–100 kPa).
    max_E_sigma : E counts as separable from the active tension (and the other parameters) only
        when the data pin it to within this 1-σ uncertainty of ln E (0.25 ≈ ±25 %; linearised,
        scaled by the reduced χ² so that model error widens it); otherwise it is held at the prior.
    multistart : start the base fit from several drags (quasi-static, at the twitch time scale,
        drag-dominated; :data:`~.starts.START_TAU_FACTORS`), a few iterations each, and finish
        the best; False = the twitch-time-scale start only.
    start_nfev : trust-region iterations of each start before the best one is finished.
    force_weight : extra weight of the pillar-deflection (force) block. "balanced" (default) =
        the force block weighs as much in total as the displacement block (√N per deflection
        sample for N VPs): a few hundred force samples against tens of thousands of
        displacement samples would otherwise let an imperfect model trade the force away for
        small displacement gains. 1 = pure noise weighting (optimal only when the model can
        describe the data). Chosen by measurement on model-driven videos and the real recording
        (docs/closed_loop.md). Statistics (scores, BIC) use the same weights.
    pillar_rim : attach the end connectors on the rims of the pillar tops when the run measured
        their edge radii (``summary["pillar_tracking"]["edge_radius_px"]``; default); False = at
        the pillar centres (the connectors of a pillar meet in one point). See
        docs/closed_loop.md for the measurement behind the default.
    twitch_source : active-tension shape of the model: "hill" (the Hill twitch, rise and decay
        fitted; default) or "himces" (the steady beat of the hiMCES hiPSC-CM model, 1 Hz
        shortening normoxia, with amplitude, onset, rate and a time stretch fitted; see
        docs/himces.md). The report states which was used.
    """

    max_rows: int | None = ui(8, label="particle rows used", min=2, max=100_000, none="all", advanced=True,
                              help="The fit uses at most this many rows of particles, evenly spaced. "
                                   "Fewer is faster; all is slowest.")
    max_cols: int | None = ui(30, label="particle columns used", min=2, max=100_000, none="all", advanced=True,
                              help="The fit uses at most this many columns of particles, evenly spaced. "
                                   "Fewer is faster; all is slowest.")
    heldout: str | float = ui("auto", label="frames kept back for checking", choices=("auto", "none"),
                              advanced=True,
                              help="Frames left out of the fit to check that an added effect also predicts motion it "
                                   "was not fitted to. auto: the last beat; a number such as 0.25: that share of "
                                   "the frames at the end; none: no check.")
    fit_hill: bool = ui(True, label="fit the twitch shape",
                        help="Also fit how steeply the active tension rises and relaxes. Untick to keep the "
                             "steepness estimated from the measured beat (fewer free parameters).")
    max_nfev: int = ui(40, label="solver iterations", min=1, max=100_000, advanced=True,
                       help="Most iterations of the fit. Raise it if the fit stops before the error settles "
                            "(slower).")
    E_kPa: float | None = ui(None, label="expected tissue stiffness E", unit="kPa", min=0.01, max=1e6, step=1.0,
                             none="no estimate",
                             help="The tissue's Young's modulus if you know it, e.g. from stretch tests. The fit "
                                  "starts there and keeps it there when the video cannot tell stiffness from "
                                  "contraction strength. No estimate: the middle of the plausible range.")
    E_min_kPa: float = ui(1.0, label="lowest plausible stiffness E", unit="kPa", min=1e-3, max=1e6, advanced=True,
                          help="The fitted tissue stiffness stays above this (hiPSC heart tissues: 2–16 kPa "
                               "reported).")
    E_max_kPa: float = ui(100.0, label="highest plausible stiffness E", unit="kPa", min=1e-3, max=1e6,
                          advanced=True,
                          help="The fitted tissue stiffness stays below this; a fit that runs into a limit "
                               "keeps E at the expected value instead.")
    max_E_sigma: float = ui(0.25, label="certainty needed to report E", min=1e-3, max=100, step=0.05,
                            advanced=True,
                            help="E counts as measured only when the video pins it to within this relative "
                                 "uncertainty (0.25 ≈ ±25 %); otherwise it is held at the expected value.")
    multistart: bool = ui(True, label="try several starting points", advanced=True,
                          help="Start from a few guesses of how fast the tissue responds and finish the best "
                               "(slower, avoids a wrong solution). Untick: one start only.")
    start_nfev: int = ui(4, label="iterations per starting point", min=1, max=10_000, advanced=True,
                         help="Iterations given to each starting point before the best one is finished.")
    force_weight: float | str = ui("balanced", label="weight of the pillar force", choices=("balanced",),
                                   advanced=True,
                                   help="How much the measured pillar force counts against the tissue motion. "
                                        "balanced: both count equally in total; 1: each sample by its noise alone.")
    pillar_rim: bool = ui(True, label="tissue attached at the pillar rims", advanced=True,
                          help="Attach the tissue's ends on the rims of the pillar tops measured in 2. Track. "
                               "Untick: at the pillar centres.")
    twitch_source: str = ui("hill", label="shape of the active tension", choices=("hill", "himces"),
                            help="hill: a smooth rise and relaxation fitted to the data; himces: the beat of the "
                                 "hiMCES hiPSC cardiomyocyte model, with its amplitude, onset, rate and duration "
                                 "fitted.")

    param_prefix: ClassVar[str] = "fit"

    def __post_init__(self):
        p = self.param_of
        _int_at_least(self, "max_rows", 2, allow_none=True)
        _int_at_least(self, "max_cols", 2, allow_none=True)
        h = self.heldout
        if isinstance(h, str):
            if h not in ("auto", "none"):
                try:
                    self.heldout = h = float(h)
                except ValueError:
                    raise InputError(f"heldout must be 'auto', 'none' or a fraction in (0, 0.9), got {h!r}.",
                                     param=p("heldout")) from None
        if not isinstance(h, str) and not (isinstance(h, (int, float)) and not isinstance(h, bool)
                                           and (h == 0 or 0 < h < 0.9)):
            raise InputError(f"heldout must be 'auto', 'none' or a fraction in (0, 0.9), got {h!r}.",
                             param=p("heldout"))
        _boolean(self, "fit_hill")
        _int_at_least(self, "max_nfev", 1)
        _positive(self, "E_kPa", allow_none=True)
        _positive(self, "E_min_kPa")
        _positive(self, "E_max_kPa")
        if not self.E_min_kPa < self.E_max_kPa:
            raise InputError(f"E_min_kPa ({self.E_min_kPa}) must be below E_max_kPa ({self.E_max_kPa}).",
                             param=(p("E_min_kPa"), p("E_max_kPa")))
        if self.E_kPa is not None and not self.E_min_kPa <= self.E_kPa <= self.E_max_kPa:
            raise InputError(f"the E prior {self.E_kPa} kPa lies outside the plausible range [{self.E_min_kPa}, "
                             f"{self.E_max_kPa}] kPa; widen E_min_kPa/E_max_kPa if it is right.", param=p("E_kPa"))
        _positive(self, "max_E_sigma")
        _boolean(self, "multistart")
        _int_at_least(self, "start_nfev", 1)
        fw = self.force_weight
        if isinstance(fw, str) and fw != "balanced":
            try:
                self.force_weight = fw = float(fw)
            except ValueError:
                raise InputError(f"force_weight must be a positive number or 'balanced', got {fw!r}.",
                                 param=p("force_weight")) from None
        if fw != "balanced":
            _positive(self, "force_weight")
        _boolean(self, "pillar_rim")
        if self.twitch_source not in ("hill", "himces"):
            raise InputError(f"twitch_source must be 'hill' or 'himces', got {self.twitch_source!r}.",
                             param=p("twitch_source"))

    @property
    def E_prior_kPa(self) -> float:
        """The prior value of E (kPa): ``E_kPa``, or the geometric mean of the plausible range."""
        return float(self.E_kPa) if self.E_kPa is not None else math.sqrt(self.E_min_kPa * self.E_max_kPa)


@dataclasses.dataclass
class DiagnoseOptions(Params):
    """Thresholds of the diagnosis (see :mod:`.diagnose`).

    n_refit : candidates refitted per step one at a time (the best by score).
    n_joint : pairs of the best ``n_joint`` candidates are also refitted jointly (from their
        joint linear estimate; compound effects are the normal case); < 2 = no joint refits.
    alpha : p-value a candidate's score test must beat to be refitted.
    min_remaining : share of a candidate's signature that must survive the projection on the
        current free parameters (else "not distinguishable").
    min_explained : share of ‖r‖² a candidate's linear step must explain to be refitted.
    bic_threshold : ΔBIC below −threshold to accept.
    min_heldout_gain : relative reduction of the held-out residual needed to accept: 1 − √(χ² ratio)
        of the noise-weighted held-out χ² (displacements + pillar deflections; for displacements
        alone the relative RMS reduction).
    min_z : at least one effect parameter this many σ from its null value.
    max_effects : stop after adding this many effects.
    max_nfev / max_nfev_effect_only : trust-region iterations of a full refit / of the first
        stage that fits the effect's own parameters only.
    """

    n_refit: int = ui(2, label="candidate effects tried per step", min=1, max=100, advanced=True,
                      help="How many of the most likely missing effects are refitted at each step (more is "
                           "slower).")
    n_joint: int = ui(3, label="candidates also tried in pairs", min=0, max=100, advanced=True,
                      help="Pairs among this many leading candidates are also refitted together, since effects "
                           "often come together; 0 or 1: no pairs.")
    alpha: float = ui(1e-3, label="significance level (p-value)", min=0, max=1, step=1e-4, advanced=True,
                      help="A candidate is tried only if the misfit shows its pattern with a p-value below this.")
    min_remaining: float = ui(0.02, label="distinctness needed", min=0, max=1, step=0.01, advanced=True,
                              help="Share of a candidate's pattern that the parameters already fitted must not "
                                   "mimic; below it the effect is called not distinguishable.")
    min_explained: float = ui(0.02, label="share of the misfit it must explain", min=0, max=1, step=0.01,
                              advanced=True,
                              help="A candidate is tried only if it could explain at least this share of the "
                                   "remaining misfit (0.02 = 2 %).")
    bic_threshold: float = ui(10.0, label="evidence needed (BIC drop)", min=0, max=1e9, step=1.0, advanced=True,
                              help="An effect is added only if it lowers the Bayesian information criterion by "
                                   "more than this (10 = very strong evidence).")
    min_heldout_gain: float = ui(0.10, label="improvement needed on the checking frames", min=-1, max=1,
                                 step=0.01, advanced=True,
                                 help="An effect is added only if it lowers the error on the frames kept back by "
                                      "at least this share (0.10 = 10 %).")
    min_z: float = ui(3.0, label="certainty needed for an effect", unit="σ", min=0, max=1e3, step=0.5,
                      advanced=True,
                      help="At least one of the effect's parameters must lie this many standard deviations "
                           "from 'no effect'.")
    max_effects: int = ui(3, label="most effects to add", min=0, max=100,
                          help="The loop stops after adding this many physical effects to the model; 0: fit the "
                               "base model only.")
    max_nfev: int = ui(30, label="solver iterations per refit", min=1, max=100_000, advanced=True,
                       help="Most iterations when the model is refitted with a candidate effect.")
    max_nfev_effect_only: int = ui(15, label="iterations fitting the effect alone", min=1, max=100_000,
                                   advanced=True,
                                   help="Iterations of the first stage, which fits only the new effect's own "
                                        "parameters before everything is refitted.")

    param_prefix: ClassVar[str] = "diagnose"

    def __post_init__(self):
        for name in ("n_refit", "max_nfev", "max_nfev_effect_only"):
            _int_at_least(self, name, 1)
        _int_at_least(self, "max_effects", 0)
        _int_at_least(self, "n_joint", 0)
        _in_range(self, "alpha", 0.0, 1.0)
        _in_range(self, "min_remaining")
        _in_range(self, "min_explained")
        _in_range(self, "min_heldout_gain", -1.0, 1.0)
        for name in ("bic_threshold", "min_z"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise InputError(f"{name} must be a number ≥ 0, got {v!r}.", param=self.param_of(name))
