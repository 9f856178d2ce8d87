"""Integrating hiMCES: beats, the steady limit cycle, solver choice.

The model is stiff (Na gating in µs, Na concentration over minutes), so it is integrated with an
implicit multistep method from :func:`scipy.integrate.solve_ivp` with the compiled Jacobian of
:mod:`.model`. The measured comparison of BDF, LSODA and Radau is in docs/himces.md; BDF is
the default because it was the fastest at the same accuracy.

Pacing (``rate_hz > 0``) integrates each beat as two pieces, the 5 ms stimulus pulse and the
rest of the period, so the solver never steps across the pulse edges. Spontaneous beating
(``rate_hz == 0``) is integrated continuously and each beat is cut at the upstroke, the
upward crossing of ``UPSTROKE_V`` located by a solver event.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import InputError
from ..params import Params
from . import model as mdl

METHODS = ("BDF", "LSODA", "Radau")
MODES = ("isometric", "shortening")
UPSTROKE_V = -0.02  # V; a spontaneous beat starts when Vm crosses −20 mV upwards
#: state scales for the error control and the limit-cycle test (typical magnitude of each state)
STATE_SCALE = np.array([
    0.1, 0.3, 3e-4, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 10.0, 1, 1, 0.05, 1, 1,
    1, 0.01, 0.01, 0.01, 0.01, 1, 1, 0.01, 1.0, 0.133,
])
MAX_SPONTANEOUS_PERIOD_S = 10.0
#: per-beat contraction of the slowest mode (Na⁺), measured at 1 Hz (docs/himces.md); used for
#: the remaining-drift estimate until the run measures its own
SLOW_MODE_FACTOR = 0.995
#: Na⁺ of the hiMCES authors' steady initial state (mM), the default clamp
NAI_REFERENCE_mM = 10.405


@dataclasses.dataclass
class HimcesSettings(Params):
    """What defines one hiMCES limit cycle (the cache key).

    Attributes
    ----------
    rate_hz : pacing rate (Hz); 0 = spontaneous beating at the model's own rate.
    mode : "isometric" (sarcomere clamped at ``sl_um``) or "shortening" (unloaded sarcomere
        with the mass–dashpot of hiMCES).
    condition : "normoxia", "hypoxia" (hypoxic changes of the paper's Table 1 only) or
        "ischemia" (hypoxia + hyperkalaemia + acidosis).
    severity : 1 (the paper's SEV1, ~5 min of ischemia) or 2 (SEV2, ~10 min); ignored in normoxia.
    ikatp : IKATP formulation, "kazbanov" (the paper's choice) or "ledezma".
    sl_um : clamped sarcomere length in isometric mode (µm); the shortening mode starts here.
    nai_mM : intracellular Na⁺ (mM) held constant; None = free, as in hiMCES. The default is
        the Na⁺ of the hiMCES authors' published steady initial state, the state the model's
        biomarkers were validated in; with free Na⁺ the 1 Hz cycle drifts over ~1000 beats to
        6.9 mM and a much smaller, slower twitch (docs/himces.md).
    """

    rate_hz: float = 1.0
    mode: str = "shortening"
    condition: str = "normoxia"
    severity: int = 1
    ikatp: str = "kazbanov"
    sl_um: float = 1.9
    nai_mM: float | None = NAI_REFERENCE_mM

    param_prefix = "himces"

    def __post_init__(self):
        if not (np.isfinite(self.rate_hz) and 0 <= self.rate_hz <= 4.0):
            raise InputError(f"hiMCES: rate_hz must be 0 (spontaneous) or a pacing rate in (0, 4] Hz, got {self.rate_hz!r}.",
                             param=self.param_of("rate_hz"))
        if self.mode not in MODES:
            raise InputError(f"hiMCES: mode must be one of {list(MODES)}, got {self.mode!r}.",
                             param=self.param_of("mode"))
        if self.condition not in mdl.CONDITIONS:
            raise InputError(f"hiMCES: condition must be one of {list(mdl.CONDITIONS)}, got {self.condition!r}.",
                             param=self.param_of("condition"))
        if self.severity not in (1, 2):
            raise InputError(f"hiMCES: severity must be 1 (SEV1) or 2 (SEV2), got {self.severity!r}.",
                             param=self.param_of("severity"))
        if self.ikatp not in ("kazbanov", "ledezma"):
            raise InputError(f"hiMCES: ikatp must be 'kazbanov' or 'ledezma', got {self.ikatp!r}.",
                             param=self.param_of("ikatp"))
        if not (1.7 <= self.sl_um <= 2.3):
            raise InputError(f"hiMCES: sl_um must be within 1.7–2.3 µm (overlap model), got {self.sl_um!r}.",
                             param=self.param_of("sl_um"))
        if self.nai_mM is not None and not (np.isfinite(self.nai_mM) and 2.0 <= self.nai_mM <= 30.0):
            raise InputError(f"hiMCES: nai_mM must be null (free Na⁺) or within 2–30 mM, got {self.nai_mM!r}.",
                             param=self.param_of("nai_mM"))
        self.nai_mM = None if self.nai_mM is None else float(self.nai_mM)
        self.rate_hz = float(self.rate_hz)
        self.severity = int(self.severity)
        self.sl_um = float(self.sl_um)
        if self.condition == "normoxia":
            self.severity = 1  # one cache entry for normoxia

    def params(self) -> np.ndarray:
        return mdl.condition_params(self.condition, self.severity, self.mode, self.ikatp,
                                    clamp_na=self.nai_mM is not None)


class _Readouts:
    """Vm (mV), [Ca²⁺]i (µM) and sarcomere length (µm) per sample, from the states ``y``."""

    y: np.ndarray

    @property
    def vm_mV(self) -> np.ndarray:
        return self.y[:, mdl.V] * 1e3

    @property
    def cai_uM(self) -> np.ndarray:
        return self.y[:, mdl.CAI] * 1e3

    @property
    def sl_um(self) -> np.ndarray:
        return self.y[:, mdl.SL]


@dataclasses.dataclass
class Trajectory(_Readouts):
    """States ``y`` (N, 32) at times ``t_s`` (N,), with the per-sample tension (kPa)."""

    t_s: np.ndarray
    y: np.ndarray
    tension_kPa: np.ndarray
    beat_starts_s: np.ndarray
    info: dict



def _tolerances(rtol: float):
    return rtol, rtol * 1e-2 * STATE_SCALE


def _solve(p, i_stim, t0, t1, y0, method, rtol, t_eval=None, events=None, max_step=np.inf):
    atol = _tolerances(rtol)[1]
    kw = {}
    if method in ("BDF", "Radau", "LSODA"):
        kw["jac"] = lambda t, y: mdl.jacobian(t, y, p, i_stim)
    sol = solve_ivp(lambda t, y: mdl.rhs(t, y, p, i_stim), (t0, t1), y0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, events=events, max_step=max_step, **kw)
    if sol.status < 0:
        raise RuntimeError(f"hiMCES integration failed at t = {sol.t[-1]:.4g} s: {sol.message}")
    return sol


def _grid(t0, t1, dt, include_end=False):
    n = int(np.floor((t1 - t0) / dt + 1e-9))
    g = t0 + dt * np.arange(n + 1)
    if not include_end and g.size and g[-1] >= t1 - 1e-12:
        g = g[:-1]
    return g


def initial_state(settings: HimcesSettings) -> np.ndarray:
    """Stored steady state nearest to ``settings`` (see :mod:`.seeds`), else the generic state."""
    from .seeds import seed_state

    y = seed_state(settings)
    y = y.copy()
    if settings.nai_mM is not None:
        y[mdl.NAI] = settings.nai_mM
    if settings.mode == "isometric":
        y[mdl.SL] = settings.sl_um
        y[mdl.INTF] = 0.0
    return y


def run_paced(settings: HimcesSettings, n_beats: int, y0=None, dt_out=5e-4, method="BDF", rtol=1e-6,
              record=True) -> tuple[Trajectory | None, np.ndarray, list]:
    """Pace ``n_beats`` beats at ``settings.rate_hz`` from ``y0``; returns (trajectory or None,
    final state, the states at each beat start)."""
    if settings.rate_hz <= 0:
        raise InputError("run_paced needs rate_hz > 0; use run_spontaneous for spontaneous beating.")
    p = settings.params()
    y = initial_state(settings) if y0 is None else np.array(y0, float)
    period = 1.0 / settings.rate_hz
    istim = mdl.stim_current(settings.rate_hz)
    ts, ys, starts = [], [], []
    nfev = 0
    for k in range(n_beats):
        t0 = k * period
        starts.append(y.copy())
        for (a, b, cur) in ((t0, t0 + mdl.STIM_DURATION_S, istim), (t0 + mdl.STIM_DURATION_S, t0 + period, 0.0)):
            if record:
                g = _grid(t0, t0 + period, dt_out)
                te = np.concatenate([g[(g >= a - 1e-12) & (g < b - 1e-12)], [b]])
            else:
                te = [b]
            sol = _solve(p, cur, a, b, y, method, rtol, t_eval=te)
            nfev += sol.nfev
            if record and sol.t.size > 1:
                ts.append(sol.t[:-1])
                ys.append(sol.y[:, :-1].T)
            y = sol.y[:, -1].copy()
    traj = None
    if record:
        t = np.concatenate(ts)
        Y = np.concatenate(ys)
        traj = Trajectory(t, Y, mdl.outputs(Y, p)[:, 0], np.arange(n_beats) * period,
                          {"method": method, "rtol": rtol, "nfev": nfev, "rate_hz": settings.rate_hz})
    return traj, y, starts


def _upstroke_event(t, y, *args):
    return y[mdl.V] - UPSTROKE_V


_upstroke_event.direction = 1.0
_upstroke_event.terminal = True


def run_spontaneous(settings: HimcesSettings, n_beats: int, y0=None, dt_out=5e-4, method="BDF", rtol=1e-6,
                    record=True) -> tuple[Trajectory | None, np.ndarray, list, np.ndarray]:
    """Let the model beat spontaneously for ``n_beats`` full beats, each cut at the upstroke.

    Starts with an unrecorded stretch up to the first upstroke. Returns (trajectory starting at
    the first upstroke (t = 0) or None, state at the last upstroke, states at each upstroke,
    the beat periods (s)).
    """
    p = settings.params()
    y = initial_state(settings) if y0 is None else np.array(y0, float)
    # 1) find the first upstroke
    sol = _solve(p, 0.0, 0.0, MAX_SPONTANEOUS_PERIOD_S, y, method, rtol, t_eval=[], events=_upstroke_event)
    if not sol.t_events[0].size:
        raise RuntimeError(f"hiMCES: no spontaneous beat within {MAX_SPONTANEOUS_PERIOD_S} s under {settings.condition}; "
                           "pace it (rate_hz > 0).")
    y = sol.y_events[0][0].copy()
    y[mdl.V] = UPSTROKE_V + 1e-9  # just past the section, so the event does not fire again at t = 0
    starts, periods, ts, ys = [y.copy()], [], [], []
    t_off = 0.0
    nfev = sol.nfev
    for _ in range(n_beats):
        te = _grid(0.0, MAX_SPONTANEOUS_PERIOD_S, dt_out) if record else []
        sol = _solve(p, 0.0, 0.0, MAX_SPONTANEOUS_PERIOD_S, y, method, rtol, events=_upstroke_event, t_eval=te)
        nfev += sol.nfev
        if not sol.t_events[0].size:
            raise RuntimeError(f"hiMCES: the spontaneous beating stopped (no upstroke within {MAX_SPONTANEOUS_PERIOD_S} s).")
        per = float(sol.t_events[0][0])
        if record:
            keep = sol.t < per
            ts.append(sol.t[keep] + t_off)
            ys.append(sol.y[:, keep].T)
        y = sol.y_events[0][0].copy()
        y[mdl.V] = UPSTROKE_V + 1e-9
        t_off += per
        periods.append(per)
        starts.append(y.copy())
    traj = None
    if record:
        t = np.concatenate(ts)
        Y = np.concatenate(ys)
        traj = Trajectory(t, Y, mdl.outputs(Y, p)[:, 0], np.concatenate([[0.0], np.cumsum(periods)[:-1]]),
                          {"method": method, "rtol": rtol, "nfev": nfev, "rate_hz": 0.0})
    return traj, y, starts, np.asarray(periods)


def beat_distance(a: np.ndarray, b: np.ndarray, settings: HimcesSettings) -> float:
    """Largest scaled difference between two beat-start states (the IntegF/SL pair is excluded
    in isometric mode, where it is frozen)."""
    d = np.abs(np.asarray(a) - np.asarray(b)) / STATE_SCALE
    if settings.mode == "isometric":
        d[[mdl.INTF, mdl.SL]] = 0.0
    return float(np.max(d))


@dataclasses.dataclass
class LimitCycle(_Readouts):
    """One steady cycle of hiMCES (t = 0 at the stimulus or the spontaneous upstroke): one beat,
    or ``beats_per_cycle`` beats when the steady rhythm repeats only every m beats
    (alternans, dropped beats); ``period_s`` is the whole cycle."""

    settings: HimcesSettings
    t_s: np.ndarray
    y: np.ndarray
    tension_kPa: np.ndarray
    period_s: float
    start_state: np.ndarray
    info: dict

    @property
    def beats_per_cycle(self) -> int:
        return int(self.info.get("beats_per_cycle", 1))

    @property
    def rate_hz(self) -> float:
        """Beat rate (Hz): beats per cycle over the cycle period."""
        return self.beats_per_cycle / self.period_s


def _beats(settings, n, y, method, rtol):
    """(state after n unrecorded beats, the n + 1 beat-start states)."""
    if settings.rate_hz > 0:
        _, y_new, starts = run_paced(settings, n, y, method=method, rtol=rtol, record=False)
    else:
        _, y_new, starts, _ = run_spontaneous(settings, n, y, method=method, rtol=rtol, record=False)
        starts = starts[:-1]
    return y_new, starts + [y_new]


_GATES = [mdl.D, mdl.F1, mdl.F2, mdl.FCA, mdl.XR1, mdl.XR2, mdl.XS, mdl.H, mdl.J, mdl.M, mdl.XF, mdl.Q, mdl.R_,
          mdl.ML, mdl.HL, mdl.RYRO, mdl.RYRC, mdl.NXB, mdl.PRE, mdl.POST, mdl.TRPL, mdl.TRPH]


def _clip_state(y: np.ndarray) -> np.ndarray:
    """Keep an extrapolated state physical: fractions in [0, 1], concentrations > 0."""
    y = y.copy()
    y[_GATES] = np.clip(y[_GATES], 0.0, 1.0)
    for i in (mdl.CAI, mdl.CASR, mdl.NAI, mdl.O2):
        y[i] = max(y[i], 1e-9)
    return y


def _repeat_distance(starts: np.ndarray, m: int, scale, frozen) -> float:
    """Largest scaled change between beat-start states ``m`` beats apart, over the last
    ``m + 2`` such pairs (inf if the block is too short)."""
    k = m + 2
    if starts.shape[0] < m + k:
        return np.inf
    d = np.abs(starts[-k:] - starts[-k - m:-m]) / scale
    d[:, frozen] = 0.0
    return float(np.max(d))


def find_limit_cycle(settings: HimcesSettings, y0=None, tol=1e-4, max_beats=1500, method="LSODA", rtol=1e-5,
                     dt_out=5e-4, block=10, max_jump_mM=3.0, max_multiple=4, time_budget_s=None) -> LimitCycle:
    """Beat until the beat-start state repeats, then record one cycle.

    The cycle may span m = 1…``max_multiple`` beats: at fast pacing hiMCES alternates (m = 2,
    alternans) or drops beats, and the state then repeats every m beats; the smallest such m
    is taken.

    With Na⁺ clamped every state settles within tens of beats: blocks of ``block`` beats run
    until the change over m beats, and its extrapolated remainder, are below ``tol``. With free
    Na⁺ the slowest mode — Na⁺ with the SR load following it, a time constant of ~200 beats at
    1 Hz — would need ~1000 beats; every other state settles within a few. So the Na⁺ drift of
    a block, F(Na_start) = Na_end − Na_start, is driven to zero by the secant method over
    clean blocks (steady monotone drift; the first step assumes the per-beat factor
    ``SLOW_MODE_FACTOR``): after each block the state moves along its last beats' direction of
    change (the slow manifold) to the predicted fixed point, the Na⁺ step capped at
    ``max_jump_mM``. Converged when the change over m beats is below ``tol`` and so is the
    remaining Na⁺ drift, per-beat drift × λ/(1 − λ) with λ the measured per-beat factor.

    ``time_budget_s``: stop (converged=False) after this wall time.
    """
    t_start = time.perf_counter()
    y = initial_state(settings) if y0 is None else np.array(y0, float)
    scale = STATE_SCALE
    frozen = [mdl.INTF, mdl.SL] if settings.mode == "isometric" else []
    free_na = settings.nai_mM is None
    block = max(int(block), 2 * max_multiple + 2)
    n = jumps = 0
    converged = False
    last, m_found = np.inf, 1
    lam = SLOW_MODE_FACTOR
    prev = None  # (Na_start, F) of the previous clean block
    hist = []
    while n < max_beats:
        na0 = y[mdl.NAI]
        y, starts = _beats(settings, block, y, method, rtol)
        starts = np.asarray(starts)
        n += block
        dist = {m: _repeat_distance(starts, m, scale, frozen) for m in range(1, max_multiple + 1)}
        m_found = min(dist, key=lambda m: (dist[m] >= tol, m))  # smallest m below tol, else m=1
        if dist[m_found] >= tol:
            m_found = 1
        last = dist[m_found]
        hist.append(last)
        clean = False
        if not free_na:
            r = hist[-1] / hist[-2] if len(hist) > 1 and hist[-2] > 0 else 0.5
            r = min(max(r, 0.0), 0.99) ** (1.0 / block)  # per-beat contraction
            remaining = last * r / (1.0 - r)
        else:
            f = y[mdl.NAI] - na0
            mu = None
            dna = np.diff(starts[-6:, mdl.NAI])
            ratios = dna[1:] / np.where(dna[:-1] == 0.0, np.nan, dna[:-1])
            clean = bool(np.all(np.isfinite(ratios)) and np.all((ratios > 0.9) & (ratios < 1.02)))
            if not clean:
                prev = None
            elif prev is not None and na0 != prev[0]:
                slope = (f - prev[1]) / (na0 - prev[0])
                if -1.0 < slope < 0.0:
                    mu = 1.0 + slope
                    lam = mu ** (1.0 / block)
            drift = abs(starts[-1, mdl.NAI] - starts[-1 - m_found, mdl.NAI]) / m_found / scale[mdl.NAI]
            remaining = drift * lam / (1.0 - lam)
        if last < tol and remaining < tol:
            converged = True
            break
        if clean:
            prev = (na0, f)
            target = -f / (mu - 1.0) - f if mu is not None else f * lam ** block / (1.0 - lam ** block)
            target = float(np.clip(target, -max_jump_mM, max_jump_mM))  # Na⁺ change beyond y_end
            direction = (starts[-1] - starts[-4]) / 3.0
            if abs(direction[mdl.NAI]) > 0 and abs(target) > tol * scale[mdl.NAI]:
                step = direction * (target / direction[mdl.NAI])
                step[frozen] = 0.0
                y = _clip_state(y + step)
                jumps += 1
        if time_budget_s is not None and time.perf_counter() - t_start > time_budget_s:
            break
    if settings.rate_hz > 0:
        traj, _, _ = run_paced(settings, m_found, y, method=method, rtol=rtol, dt_out=dt_out)
        period = m_found / settings.rate_hz
    else:
        traj, _, _, periods = run_spontaneous(settings, m_found, y, method=method, rtol=rtol, dt_out=dt_out)
        period = float(np.sum(periods))
    v = traj.y[:, mdl.V]
    n_up = int(np.count_nonzero((v[:-1] < UPSTROKE_V) & (v[1:] >= UPSTROKE_V)))
    if settings.rate_hz == 0:
        n_up = m_found
    info = {
        "beats": n, "jumps": jumps, "converged": converged, "last_change": last, "beats_per_cycle": m_found,
        "upstrokes_per_cycle": n_up,
        "method": method, "rtol": rtol, "wall_s": time.perf_counter() - t_start,
    }
    return LimitCycle(settings, traj.t_s, traj.y, traj.tension_kPa, period, y.copy(), info)
