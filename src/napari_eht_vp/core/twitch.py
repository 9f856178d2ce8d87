"""Active-tension twitch of hiPSC cardiomyocytes.

The default source is a *Hill-rise × Hill-decay* curve,

    f(s) = s^n / (a^n + s^n) · b^m / (b^m + s^m),     s = time since activation (s),

normalised so that its maximum is 1 and scaled by ``peak_kPa``. Unlike a difference of
exponentials it has the sigmoidal onset of a real twitch. The defaults
(a = 59.2 ms, n = 3.0, b = 229.3 ms, m = 5.20) give time to peak 130 ms, RT50 110 ms and
RT90 230 ms, with RT measured *from the peak* (hiPSC-CM values, hiMCES at 1 Hz).
:meth:`HillTwitch.from_metrics` solves for (a, b, m) from user-given TTP/RT50/RT90.

Sources are pluggable: anything with ``tension_kPa(t_s) -> ndarray`` works
(:class:`HillTwitch`, :class:`TraceTwitch` from a CSV trace, or a future cell model).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from .errors import InputError
from .params import Params, ui


@runtime_checkable
class TensionSource(Protocol):
    """Anything that returns active tension (kPa) at times ``t_s`` (s), activation shifted by
    ``delay_s`` (s; broadcastable against ``t_s``, e.g. per-element conduction delays)."""

    def tension_kPa(self, t_s, delay_s=0.0) -> np.ndarray: ...


def hill_shape(s, a, n, b, m):
    """Unnormalised Hill twitch shape s^n/(a^n + s^n) · b^m/(b^m + s^m) at times s ≥ 0 (s clipped at 0;
    a, b in the units of s: rise and decay half-times; n, m: Hill exponents)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, None)
    sn = s**n
    return sn / (a**n + sn) * (b**m / (b**m + s**m))


@functools.lru_cache(maxsize=4096)
def _shape_metrics(a, n, b, m, horizon=2.0, dt=1e-5):
    """(time to peak, RT50, RT90, peak) of one twitch shape (s); cached per shape."""
    s = np.arange(0.0, horizon, dt)
    f = hill_shape(s, a, n, b, m)
    i = int(np.argmax(f))
    peak = f[i]
    after = f[i:]
    r50 = s[i + int(np.argmax(after <= 0.5 * peak))] - s[i]
    r90 = s[i + int(np.argmax(after <= 0.1 * peak))] - s[i]
    return float(s[i]), float(r50), float(r90), float(peak)


@dataclasses.dataclass
class HillTwitch(Params):
    """Periodic Hill-rise × Hill-decay twitch.

    Attributes
    ----------
    peak_kPa : peak active tension (kPa).
    rate_hz : beat rate (Hz); 0 means a single twitch at ``onset_s``.
    onset_s : time of the first activation (s).
    rise_s, rise_hill : half-rise time a (s) and Hill exponent n of the rise.
    decay_s, decay_hill : half-decay time b (s) and Hill exponent m of the decay.
    n_beats : number of beats (None: as many as the time axis holds).
    """

    peak_kPa: float = ui(1.5, label="peak active tension", unit="kPa", min=0, max=1e4,
                         help="Largest contractile tension of a beat.")
    rate_hz: float = ui(1.0, label="beat rate", unit="Hz", min=0, max=20, step=0.05,
                        help="Beats per second (0 = a single twitch). Start from the measured rate.")
    onset_s: float = ui(0.1, label="first activation", unit="s", min=-1e3, max=1e4, step=0.01,
                        help="When the first beat's tension starts rising.")
    rise_s: float = ui(0.0592, label="half-rise time", unit="s", min=1e-4, max=100, step=0.005,
                       help="Time from the activation to half of the peak tension.")
    rise_hill: float = ui(3.0, label="rise steepness", min=0.1, max=100, advanced=True,
                          help="Hill exponent of the rise (larger = sharper onset).")
    decay_s: float = ui(0.2293, label="half-relaxation time", unit="s", min=1e-4, max=100, step=0.01,
                        help="Time from the activation until the tension has relaxed to half.")
    decay_hill: float = ui(5.20, label="relaxation steepness", min=0.1, max=100, advanced=True,
                           help="Hill exponent of the decay (larger = faster final relaxation).")
    n_beats: int | None = ui(None, label="number of beats", min=0, max=100000, none="all", advanced=True,
                             help="Stop after this many beats.")

    param_prefix = "model.twitch"

    def __post_init__(self):
        bad = [n for n in ("rise_s", "decay_s", "rise_hill", "decay_hill") if not getattr(self, n) > 0]
        if bad:
            raise InputError(f"HillTwitch: rise_s, decay_s and the Hill exponents must be > 0 (not {', '.join(bad)}).",
                             param=tuple(self.param_of(n) for n in bad) if len(bad) > 1 else self.param_of(bad[0]))
        if not self.rate_hz >= 0:
            raise InputError("HillTwitch: rate_hz must be >= 0 (0 = a single twitch).", param=self.param_of("rate_hz"))

    # -- shape -----------------------------------------------------------------------
    def _norm(self) -> float:
        return _shape_metrics(float(self.rise_s), float(self.rise_hill), float(self.decay_s), float(self.decay_hill))[3]

    def shape(self, s) -> np.ndarray:
        """Single-twitch shape (peak 1) at times ``s`` since activation (s)."""
        return hill_shape(s, self.rise_s, self.rise_hill, self.decay_s, self.decay_hill) / self._norm()

    def activation_times(self, t_end_s: float) -> np.ndarray:
        """Activation instants (s) up to ``t_end_s``."""
        if self.rate_hz == 0:
            return np.array([self.onset_s])
        n = int(np.floor((t_end_s - self.onset_s) * self.rate_hz)) + 1
        if self.n_beats is not None:
            n = min(n, int(self.n_beats))
        return self.onset_s + np.arange(max(n, 0)) / self.rate_hz

    def tension_kPa(self, t_s, delay_s=0.0) -> np.ndarray:
        """Active tension (kPa) at times ``t_s`` (s); ``delay_s`` shifts activation (s).

        ``delay_s`` may be an array broadcastable against ``t_s`` (e.g. a per-element
        conduction delay of shape (n_elements, 1) against t of shape (T,)).
        """
        t = np.asarray(t_s, dtype=float)
        d = np.asarray(delay_s, dtype=float)
        t_end = float(np.max(t)) if t.size else 0.0
        norm = self._norm()
        out = np.zeros(np.broadcast(t, d).shape)
        for t0 in self.activation_times(t_end):
            out += hill_shape(t - d - t0, self.rise_s, self.rise_hill, self.decay_s, self.decay_hill)
        return self.peak_kPa * out / norm

    def metrics(self) -> dict:
        """Time to peak, RT50 and RT90 (s, RT from the peak) of one twitch."""
        ttp, r50, r90, _ = _shape_metrics(float(self.rise_s), float(self.rise_hill), float(self.decay_s),
                                          float(self.decay_hill))
        return {"time_to_peak_s": ttp, "rt50_s": r50, "rt90_s": r90}

    @classmethod
    def from_metrics(
        cls, time_to_peak_s=0.13, rt50_s=0.11, rt90_s=0.23, rise_hill=3.0, **kwargs
    ) -> "HillTwitch":
        """Twitch with the given time to peak, RT50 and RT90 (s, RT from the peak)."""
        from scipy.optimize import minimize

        target = np.array([time_to_peak_s, rt50_s, rt90_s], dtype=float)
        if np.any(target <= 0) or rt90_s <= rt50_s:
            raise InputError("from_metrics: need 0 < RT50 < RT90 and a positive time to peak.")

        def cost(q):
            a, b, m = np.exp(q)
            got = np.array(_shape_metrics(float(a), float(rise_hill), float(b), float(m),
                                          horizon=6 * (time_to_peak_s + rt90_s), dt=2e-5)[:3])
            return float(np.sum(((got - target) / target) ** 2))

        q0 = np.log([0.455 * time_to_peak_s, time_to_peak_s + rt50_s * 0.9, 5.2])
        res = minimize(cost, q0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-14, "maxiter": 3000})
        a, b, m = np.exp(res.x)
        if res.fun > 1e-4:
            raise InputError(
                f"from_metrics: no Hill twitch with rise exponent {rise_hill} matches TTP={time_to_peak_s}, "
                f"RT50={rt50_s}, RT90={rt90_s} s; try another rise_hill or a user trace (TraceTwitch)."
            )
        return cls(rise_s=float(a), rise_hill=rise_hill, decay_s=float(b), decay_hill=float(m), **kwargs)


@dataclasses.dataclass
class TraceTwitch(Params):
    """User-supplied tension trace, linearly resampled; zero outside the trace.

    ``time_s`` and ``tension_kPa`` are equal-length lists. ``scale`` multiplies the trace.
    """

    param_prefix = "model.twitch"

    time_s: list = dataclasses.field(default_factory=list)
    tension_kPa_values: list = dataclasses.field(default_factory=list)
    scale: float = 1.0

    def __post_init__(self):
        t = np.asarray(self.time_s, float)
        v = np.asarray(self.tension_kPa_values, float)
        if t.ndim != 1 or t.shape != v.shape or t.size < 2:
            raise InputError("TraceTwitch: need two equal-length columns time_s, tension_kPa with >= 2 rows.",
                             param=(self.param_of("time_s"), self.param_of("tension_kPa_values")))
        if np.any(np.diff(t) <= 0):
            raise InputError("TraceTwitch: time_s must be strictly increasing.", param=self.param_of("time_s"))

    @classmethod
    def from_csv(cls, path) -> "TraceTwitch":
        """Read a CSV with header ``time_s,tension_kPa``."""
        path = Path(path)
        try:
            data = np.genfromtxt(path, delimiter=",", names=True)
        except OSError as exc:
            raise InputError(f"{path}: cannot read tension trace ({exc}).") from exc
        names = data.dtype.names or ()
        if "time_s" not in names or "tension_kPa" not in names:
            raise InputError(f"{path}: a tension trace needs the header 'time_s,tension_kPa' (found {names}).")
        return cls(time_s=data["time_s"].tolist(), tension_kPa_values=data["tension_kPa"].tolist())

    def tension_kPa(self, t_s, delay_s=0.0) -> np.ndarray:
        t = np.asarray(t_s, float) - np.asarray(delay_s, float)
        return self.scale * np.interp(t, np.asarray(self.time_s), np.asarray(self.tension_kPa_values), left=0.0, right=0.0)
