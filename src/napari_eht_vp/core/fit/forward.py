"""The forward model of the fit: the spring network of :mod:`napari_eht_vp.core.model`.

:class:`NetworkModel` maps a flat dict of parameter values (base keys and ``"effect.param"``
keys) to a :class:`~.problem.Prediction` (VP displacements and pillar deflections relative to
the reference frame, the pillar force).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading

import numpy as np

from ..errors import InputError
from ..twitch import HillTwitch
from .problem import Prediction

__all__ = ["NetworkModel", "effects_from_values"]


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
    ``twitch``: the active-tension template (default HillTwitch; a
    :class:`~napari_eht_vp.core.himces.HimcesTwitch` makes the hiMCES beat the shape, with
    ``peak_kPa``, ``onset_s``, ``rate_hz`` and ``time_scale`` taken from the values).

    Simulations are memoised (least recently used, up to :attr:`cache_bytes` of predictions):
    the loop asks for the same parameter values again — each refit's start point, the base
    columns of the candidates' Jacobians at the same fit (how often: docs/performance.md). An
    effect at its null is the model without it (same key). The cached predictions are
    read-only and shared: they are the same numbers a new run gives.

    :meth:`predict_linearised` gives a Jacobian's stepped points without a run each: the runs
    for parameter sets near a simulated one, from forward sensitivities through the implicit
    integrator (:func:`~napari_eht_vp.core.model.integrate.linearised_runs`).
    """

    #: converged step states kept for :meth:`predict_linearised` (the latest runs)
    n_states = 4

    #: memory for memoised predictions (bytes)
    cache_bytes = 64 * 2**20

    def __init__(self, network, time_s, reference_frame: int = 0, template=None, twitch=None):
        from ..model import EFFECTS, ModelParams  # noqa: PLC0415

        self.network = network
        self.time_s = np.asarray(time_s, float)
        self.reference_frame = int(reference_frame)
        if template is None:
            # the integrator step: the output interval (≤ 10 ms): integration error ≪ tracking noise
            dt_out = float(np.median(np.diff(self.time_s))) if self.time_s.size > 1 else 0.005
            template = ModelParams(max_dt_s=float(np.clip(dt_out, 0.002, 0.01)))
        if twitch is not None:
            template = dataclasses.replace(template, twitch=twitch)
        self.template = template
        self._nulls = {}
        for name, spec in EFFECTS.items():
            params = getattr(spec, "parameters", None) or {}
            self._nulls[name] = {p: getattr(ps, "null", None) for p, ps in params.items()}
        self._memo: collections.OrderedDict = collections.OrderedDict()
        self._memo_bytes = 0
        self._memo_lock = threading.Lock()
        self._states: collections.OrderedDict = collections.OrderedDict()
        self.n_simulations = 0  # runs of the network model (cache misses)
        self.n_linearised = 0  # first-order predictions (predict_linearised)

    def _key(self, values: dict):
        """The simulation's identity: the scalar values, effects at their null left out (None:
        not memoisable)."""
        base, eff = [], []
        for k, v in values.items():
            if not np.isscalar(v):
                return None
            (eff if "." in k else base).append((k, float(v)))
        effects = effects_from_values(dict(eff), self._nulls)
        return tuple(sorted(base)), tuple(sorted((e, tuple(sorted(d.items()))) for e, d in effects.items()))

    @property
    def twitch_source(self) -> str:
        """"himces" when the template's twitch is a hiMCES beat, else "hill"."""
        return "himces" if getattr(self.template.twitch, "source", None) == "himces" else "hill"

    def model_params(self, values: dict):
        tw = self.template.twitch
        if self.twitch_source == "himces":  # the hiMCES beat: amplitude and timing free
            keys = ("peak_kPa", "onset_s", "rate_hz", "time_scale")
            twitch = tw.replace(**{k: float(values[k]) for k in keys if k in values})
        else:
            # the template's field values (scalars: asdict's deep copy would give the same values)
            kw = {f.name: getattr(tw, f.name) for f in dataclasses.fields(tw)} if isinstance(tw, HillTwitch) else {}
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
        key = self._key(values)
        if key is not None:
            with self._memo_lock:
                hit = self._memo.get(key)
                if hit is not None:
                    self._memo.move_to_end(key)
                    return hit
        pred = self._simulate(values)
        if key is not None:
            arrays = [a for a in (pred.disp_um, pred.deflection_um, pred.force_uN) if a is not None]
            for a in arrays:
                a.setflags(write=False)
            size = sum(a.nbytes for a in arrays)
            with self._memo_lock:
                if key not in self._memo and size <= self.cache_bytes:
                    self._memo[key] = pred
                    self._memo_bytes += size
                    while self._memo_bytes > self.cache_bytes:
                        _k, old = self._memo.popitem(last=False)
                        self._memo_bytes -= sum(a.nbytes for a in (old.disp_um, old.deflection_um, old.force_uN)
                                                if a is not None)
        return pred

    def _simulate(self, values: dict) -> Prediction:
        from ..model import simulate  # noqa: PLC0415

        self.n_simulations += 1
        params = self.model_params(values)
        states: dict = {}
        try:
            sim = simulate(self.network, params, self.time_s, element_forces=False, _states=states)
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:  # diverging trial point
            if isinstance(exc, InputError):
                raise
            n = self.network_n_nodes()
            bad = np.full((self.time_s.size, n, 2), np.nan)
            return Prediction(bad, np.full((self.time_s.size, 2), np.nan))
        key = self._key(values)
        if states and key is not None:
            with self._memo_lock:
                self._states[key] = states
                self._states.move_to_end(key)
                while len(self._states) > self.n_states:
                    self._states.popitem(last=False)
        return self._prediction(sim)

    def predict_linearised(self, values: dict, variants: list, exact: bool = True) -> list:
        """Predictions for the value sets ``variants`` near ``values`` from forward sensitivities
        (a list with None where a variant cannot be derived so: the caller simulates those).

        ``values`` is simulated first unless one of the latest runs was at exactly these values.
        ``exact``: each variant is its own run to the integrator's Newton tolerance (Newton
        iterations started from the linear response, sharing one factorisation per step); False:
        the first-order prediction alone (differs from a run at second order in the step).
        """
        from ..model.integrate import linearised_runs  # noqa: PLC0415

        key = self._key(values)
        if key is None:
            return [None] * len(variants)
        with self._memo_lock:
            states = self._states.get(key)
        if states is None:
            self._simulate(values)
            with self._memo_lock:
                states = self._states.get(key)
        if states is None:  # not a compiled implicit run (or it diverged): no tangents
            return [None] * len(variants)
        sims = linearised_runs(self.network, states, [self.model_params(v) for v in variants], exact=exact)
        out = [None if s is None else self._prediction(s) for s in sims]
        self.n_linearised += sum(p is not None for p in out)
        return out

    def _prediction(self, sim) -> Prediction:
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
