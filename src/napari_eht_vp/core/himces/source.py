"""hiMCES as an active-tension source of the spring-network model.

:class:`HimcesTwitch` has the interface of :class:`..twitch.HillTwitch`
(``tension_kPa(t_s, delay_s)``, ``peak_kPa``, ``rate_hz``, ``onset_s``, ``n_beats``) and
serialises to the session/summary like it (``{"source": "himces", ...}``). The beat shape is
the steady limit cycle of hiMCES (cached on disk, :mod:`.cache`), above its diastolic minimum,
scaled so that its peak is ``peak_kPa`` — the network's peak tension, as the source study
scaled hiMCES by element cross-section — and repeated at the activation instants. With
``time_scale`` ≠ 1 the beat is stretched in time (the "timing free" fit of the loop); with
``peak_kPa = None`` the model's own cell-level tension (kPa) is used unscaled.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError
from ..params import Params
from .simulate import NAI_REFERENCE_mM, HimcesSettings


@dataclasses.dataclass
class HimcesTwitch(Params):
    """Periodic active tension from the hiMCES limit cycle.

    Attributes
    ----------
    source : always "himces" (tells the session reader which source this is).
    peak_kPa : peak active tension (kPa) the beat is scaled to; None = hiMCES's own kPa.
    rate_hz : pacing rate (Hz); 0 = spontaneous (the period is the model's own).
    onset_s : time of the first activation (s): the stimulus, or the upstroke when spontaneous.
    mode, condition, severity, nai_mM : hiMCES settings (:class:`~.simulate.HimcesSettings`).
    time_scale : stretch of the beat shape in time (1 = as simulated; >1 slower). The beats
        stay at ``rate_hz``; stretched beats that outlast the period add up as in HillTwitch.
    n_beats : number of beats (None: as many as the time axis holds); when the steady rhythm
        repeats every m beats (alternans at fast pacing) it is rounded up to whole cycles.
    """

    source: str = "himces"
    peak_kPa: float | None = 1.5
    rate_hz: float = 1.0
    onset_s: float = 0.1
    mode: str = "shortening"
    condition: str = "normoxia"
    severity: int = 1
    nai_mM: float | None = NAI_REFERENCE_mM
    time_scale: float = 1.0
    n_beats: int | None = None

    param_prefix = "model.twitch"

    def __post_init__(self):
        if self.source != "himces":
            raise InputError(f"HimcesTwitch: source must be 'himces', got {self.source!r}.",
                             param=self.param_of("source"))
        if self.peak_kPa is not None and not (np.isfinite(self.peak_kPa) and self.peak_kPa >= 0):
            raise InputError("HimcesTwitch: peak_kPa must be >= 0 or null (the model's own kPa).",
                             param=self.param_of("peak_kPa"))
        if not (np.isfinite(self.time_scale) and 0.2 <= self.time_scale <= 5.0):
            raise InputError(f"HimcesTwitch: time_scale must be within 0.2–5, got {self.time_scale!r}.",
                             param=self.param_of("time_scale"))
        self.settings()  # validates the hiMCES settings (param "himces.<field>")
        self._shape = None

    def settings(self) -> HimcesSettings:
        return HimcesSettings(rate_hz=self.rate_hz, mode=self.mode, condition=self.condition,
                              severity=self.severity, nai_mM=self.nai_mM)

    # -- the beat ----------------------------------------------------------------------------
    def cycle(self):
        """The hiMCES limit cycle behind this source (computed once, then cached)."""
        from .cache import limit_cycle

        return limit_cycle(self.settings())

    def _beat(self):
        key = (self.rate_hz, self.mode, self.condition, self.severity, self.nai_mM)
        if self._shape is None or self._shape[0] != key:
            cyc = self.cycle()
            f = cyc.tension_kPa - float(np.min(cyc.tension_kPa))
            t = np.append(cyc.t_s, cyc.period_s)
            f = np.append(f, f[0])  # periodic: the beat ends where the next starts
            self._shape = (key, t, f, float(np.max(f)), float(cyc.period_s), cyc.beats_per_cycle)
        return self._shape[1:5]

    @property
    def beats_per_cycle(self) -> int:
        """Beats in one steady cycle (2 under alternans at fast pacing)."""
        self._beat()
        return int(self._shape[5])

    @property
    def cycle_period_s(self) -> float:
        """Repetition period of the steady cycle (s): beats per cycle / rate when paced, the
        model's own (stretched) period when spontaneous."""
        if self.rate_hz > 0:
            return self.beats_per_cycle / self.rate_hz
        return self._beat()[3] * self.time_scale

    def shape(self, s) -> np.ndarray:
        """One steady cycle (peak 1) at times ``s`` since its activation (s); zero outside."""
        t, f, fmax, _ = self._beat()
        s = np.asarray(s, float) / self.time_scale
        return np.interp(s, t, f, left=0.0, right=0.0) / fmax

    def activation_times(self, t_end_s: float) -> np.ndarray:
        """Start times (s) of the steady cycles up to ``t_end_s`` (each ``beats_per_cycle`` beats)."""
        n = int(np.floor((t_end_s - self.onset_s) / self.cycle_period_s)) + 1
        if self.n_beats is not None:
            n = min(n, int(np.ceil(int(self.n_beats) / self.beats_per_cycle)))
        return self.onset_s + np.arange(max(n, 0)) * self.cycle_period_s

    def tension_kPa(self, t_s, delay_s=0.0) -> np.ndarray:
        """Active tension (kPa) at times ``t_s`` (s), activation shifted by ``delay_s`` (s;
        broadcastable against ``t_s``)."""
        t = np.asarray(t_s, float)
        d = np.asarray(delay_s, float)
        tt = t - d
        _, _, fmax, per_model = self._beat()
        period = self.cycle_period_s
        length = per_model * self.time_scale  # duration of one (stretched) cycle
        n_cycles = None if self.n_beats is None else int(np.ceil(int(self.n_beats) / self.beats_per_cycle))
        rel = tt - self.onset_s
        k = np.floor(rel / period)
        phase = rel - k * period
        out = np.zeros(np.broadcast(t, d).shape)
        for j in range(int(np.ceil(length / period - 1e-9))):
            cyc = k - j  # the cycle whose (j+1)-th period this sample lies in
            ok = cyc >= 0
            if n_cycles is not None:
                ok &= cyc < n_cycles
            out += np.where(ok, self.shape(phase + j * period), 0.0)
        return out * (fmax if self.peak_kPa is None else float(self.peak_kPa))

    def metrics(self) -> dict:
        """Time to peak (from activation), RT50 and RT90 (from the peak) of one beat (s)."""
        from .biomarkers import tension_biomarkers

        t, f, _, per = self._beat()
        tb = tension_biomarkers(t[:-1] * self.time_scale, f[:-1], per * self.time_scale)
        return {"time_to_peak_s": tb["time_to_peak_ms"] * 1e-3, "rt50_s": tb["RT50_ms"] * 1e-3,
                "rt90_s": tb["RT90_ms"] * 1e-3, "rise_10_to_peak_s": tb["rise_10_to_peak_ms"] * 1e-3}


def tension_source(kind: str, base=None, *, mode: str = "shortening", condition: str = "normoxia", severity: int = 1,
                   nai_mM: float | None = NAI_REFERENCE_mM, time_scale: float = 1.0, trace_as_is: bool = False):
    """The active-tension source named ``kind``, scaled to the network's peak tension.

    ``kind``: "twitch" → ``base`` (the parameters' twitch, default HillTwitch()) unchanged;
    "himces" → a :class:`HimcesTwitch` with ``base``'s ``peak_kPa``, ``rate_hz``, ``onset_s``
    and ``n_beats`` and the given hiMCES settings; a path to a ``.csv`` with columns
    ``time_s,tension_kPa`` (e.g. ``eht-vp himces``'s tension.csv) → a TraceTwitch scaled so
    that its peak is ``base``'s peak (``trace_as_is``: the file's kPa). Used by
    ``eht-vp simulate --active-tension`` and the Model widget. Building a HimcesTwitch does not
    compute anything; its first ``tension_kPa`` call computes the limit cycle unless
    :func:`~.cache.cached_cycle` has it (≈ 3–10 s; call ``source.cycle()`` in a worker first).
    """
    from pathlib import Path

    from ..twitch import HillTwitch, TraceTwitch

    base = HillTwitch() if base is None else base
    peak = getattr(base, "peak_kPa", None)
    peak = 1.5 if peak is None else float(peak)
    if kind == "twitch":
        return base
    if kind == "himces":
        return HimcesTwitch(peak_kPa=peak, rate_hz=float(getattr(base, "rate_hz", 1.0)),
                            onset_s=float(getattr(base, "onset_s", 0.1)), n_beats=getattr(base, "n_beats", None),
                            mode=mode, condition=condition, severity=severity, nai_mM=nai_mM, time_scale=time_scale)
    path = Path(kind)
    if path.suffix.lower() != ".csv":
        raise InputError(f"active tension must be 'twitch', 'himces' or a .csv trace, got {kind!r}.",
                         param="twitch_source")
    if not path.is_file():
        raise InputError(f"the tension trace {path} does not exist.", param="twitch_source")
    trace = TraceTwitch.from_csv(path)
    if not trace_as_is:
        top = float(np.max(np.abs(trace.tension_kPa_values)))
        if top <= 0:
            raise InputError(f"{path}: the tension trace is zero everywhere; it cannot be scaled to {peak} kPa.",
                             param="twitch_source")
        trace.scale = peak / top
    return trace
