"""Time integration of the overdamped network: ``simulate(network, params, t_s) -> SimResult``.

Dynamics (inertia neglected, one global drag γ per node, pillar nodes ``gamma_pillar``)::

    Γ·v + C(x)·v = F_spring(x) + F_active(x, t)       (C: assembled Kelvin–Voigt dashpots)

* ``integrator="implicit"`` (default): BDF2 (``implicit_order=2``; the first step is backward
  Euler) or backward Euler (``implicit_order=1``), both A-stable, so any γ and Δt work. Each
  step solves the nonlinear equations exactly (to 1e-10 µm) by Newton iterations with the sparse
  analytic Jacobian ``Γ/(h·c) + C/(h·c) + K(x)`` (``scipy.sparse.linalg.splu``). The
  factorisation is reused across iterations and steps while it keeps converging fast (contraction
  < 0.3 per iteration) and refreshed otherwise, so a beat costs a few factorisations. The dashpot
  forces use the same implicit velocity ``v = (x − history)/(h·c)``, i.e. the velocity-dependent
  (DAE-like) system is solved consistently, not lagged. A step that fails to converge is halved
  (adaptive sub-stepping).
* ``integrator="explicit"``: forward Euler as in the study, ``x ← x + Δt·v`` with
  ``(Γ + C(x))·v = F(x, t)`` solved at every step when dashpots are present. Stable only for
  ``Δt < 2/λ_max`` of the generalised eigenproblem ``K·φ = λ·(Γ + C)·φ`` (= 2γ/λ_max(K) for
  uniform drag without dashpots). The limit is estimated with the stiffness at rest plus the
  geometric stiffness of the peak active tension; a larger Δt is refused (:class:`InputError`),
  one above 80 % of it warns (:class:`StabilityWarning`).

Output is sampled exactly at the requested times ``t_s``: every output interval is split into an
integer number of equal internal steps no longer than ``dt_s`` (or ``max_dt_s``). The network
is at rest (reference geometry, zero velocity) at ``t_s[0]``; active tension is evaluated at
absolute times, so ``t_s`` should start before the first activation for a rest reference.
"""

from __future__ import annotations

import functools
import os
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import minimize_scalar

from ..errors import InputError, SimulationError, StabilityWarning
from .effects import make_setup
from ._kernels import HAVE_NUMBA, band_ordering, explicit_run, implicit_run, tangent_run
from ..twitch import HillTwitch, hill_shape
from .forces import Mechanics
from .network import Network
from .params import ModelParams
from .results import SimResult


_XTOL_UM = 1e-10
_MIN_VARIANTS_PER_THREAD = 8  # linearised_runs: variants per thread at least
_MAX_ITER = 25
_MAX_HALVINGS = 12


def _as_params(params) -> ModelParams:
    if params is None:
        return ModelParams()
    if isinstance(params, ModelParams):
        return params
    return ModelParams.from_dict(params)


def _time_grid(t: np.ndarray, dt: float):
    """Internal step times and the index of every output time in them."""
    gaps = np.diff(t)
    n = np.maximum(1, np.ceil(gaps / dt - 1e-9).astype(int))
    out_index = np.concatenate([[0], np.cumsum(n)])
    k = np.repeat(np.arange(gaps.size), n)  # interval of every internal step
    j = np.arange(k.size) - out_index[:-1][k] + 1  # 1..n[k] within the interval
    steps = np.concatenate([t[:1], t[k] + gaps[k] * j / n[k]])
    steps[out_index] = t  # exact output times
    return steps, out_index


@functools.lru_cache(maxsize=256)
def _hill_peak(a: float, n: float, b: float, m: float) -> float:
    """Exact maximum of the Hill-rise × Hill-decay shape (smooth in its parameters)."""
    lo, hi = 1e-3 * min(a, b), 20.0 * max(a, b)
    s = np.geomspace(lo, hi, 400)
    f = hill_shape(s, a, n, b, m)
    k = int(np.argmax(f))
    x0, x1 = np.log(s[max(k - 1, 0)]), np.log(s[min(k + 1, s.size - 1)])
    res = minimize_scalar(lambda q: -hill_shape(np.exp(q), a, n, b, m), bounds=(x0, x1), method="bounded",
                          options={"xatol": 1e-12})
    return float(max(-res.fun, f[k]))


def _finite_positive_power(x, p) -> bool:
    """True when x**p (floats) is finite and > 0."""
    try:
        return 0.0 < float(x) ** float(p) < np.inf
    except (OverflowError, ZeroDivisionError, ValueError):
        return False


def _hill_tension_at(tw: HillTwitch, shifted_t: np.ndarray, t_end: float) -> np.ndarray:
    """HillTwitch.tension_kPa at delay-shifted times (same formula, exact and cached peak);
    beats are those up to ``t_end`` (the latest unshifted time)."""
    norm = _hill_peak(float(tw.rise_s), float(tw.rise_hill), float(tw.decay_s), float(tw.decay_hill))
    out = np.zeros(shifted_t.shape)
    # a beat adds exactly 0 to the rows (times) whose every shifted time is at or before its
    # activation (the shape is 0 at s ≤ 0 when a^n and b^m are finite and > 0): with the rows'
    # latest shifted times non-decreasing, only the rows after the activation are evaluated
    latest = shifted_t.max(axis=1) if shifted_t.ndim == 2 and shifted_t.shape[1] else None
    if (latest is None or not np.all(np.isfinite(latest)) or np.any(np.diff(latest) < 0)
            or not (_finite_positive_power(tw.rise_s, tw.rise_hill) and _finite_positive_power(tw.decay_s, tw.decay_hill))):
        latest = None
    for t0 in tw.activation_times(t_end):
        k = 0 if latest is None else int(np.searchsorted(latest, t0, side="right"))
        out[k:] += hill_shape(shifted_t[k:] - t0, tw.rise_s, tw.rise_hill, tw.decay_s, tw.decay_hill)
    return tw.peak_kPa * out / norm


def _tension_kPa(twitch, t: np.ndarray, delay_s: np.ndarray) -> np.ndarray:
    """Active tension (kPa) at times t (S,) for elements with delays (E,): shape (S, E)."""
    if delay_s.size == 0:
        return np.zeros((t.size, 0))
    if type(twitch) is HillTwitch:
        # activation instants are taken up to max(t) as in HillTwitch.tension_kPa
        tt = np.asarray(t, float)
        norm_t = tt[:, None] - delay_s[None, :] if np.any(delay_s != delay_s[0]) else (tt - delay_s[0])[:, None]
        base = _hill_tension_at(twitch, norm_t, float(np.max(tt)) if tt.size else 0.0)
        return np.broadcast_to(base, (tt.size, delay_s.size)).copy()
    def call(tt, dd):
        try:
            return twitch.tension_kPa(tt, delay_s=dd)
        except TypeError:  # a plain TensionSource without delay support: shift the time instead
            return twitch.tension_kPa(tt - dd)

    if np.all(delay_s == delay_s[0]):
        tv = np.asarray(call(t, float(delay_s[0])), float).reshape(t.size)
        return np.repeat(tv[:, None], delay_s.size, axis=1)
    out = np.asarray(call(t[:, None], delay_s[None, :]), float)
    return np.broadcast_to(out, (t.size, delay_s.size)).copy()


def _check_times(t_s) -> np.ndarray:
    t = np.asarray(t_s, float).reshape(-1)
    if t.size < 1 or not np.all(np.isfinite(t)):
        raise InputError("simulate: t_s must be a non-empty array of finite times (s).")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise InputError("simulate: t_s must be strictly increasing (s).")
    return t


def stable_dt_explicit(network: Network, params=None, t_s=None) -> float:
    """Largest stable forward-Euler step (s): 2/λ_max of K·φ = λ·(Γ + C)·φ.

    K is the tangent stiffness at rest including the geometric stiffness of the peak active
    tension reached over ``t_s`` (if given); Γ the node drag; C the assembled dashpots.
    """
    params = _as_params(params)
    setup = make_setup(network, params)
    mech = Mechanics(network, params, setup)
    return _stable_dt(mech, params, None if t_s is None else _check_times(t_s))


def _stable_dt(mech: Mechanics, params: ModelParams, t) -> float:
    act = np.zeros(mech.active_idx.size)
    if t is not None and mech.active_idx.size:
        tk = _tension_kPa(params.twitch, t, mech.delay_s) * 1e-3 * mech.active_area[None, :]
        act = tk[int(np.argmax(np.abs(tk).sum(axis=1)))]
    K = mech.stiffness_matrix(active_uN=act)
    n = K.shape[0]
    if mech.has_dashpots:
        D = mech.damping_matrix()
        # symmetric generalised problem K φ = λ D φ via the Cholesky factor of the (SPD) D
        Dd = D.toarray()
        Lc = scipy.linalg.cholesky(Dd, lower=True)
        A = scipy.linalg.solve_triangular(Lc, scipy.linalg.solve_triangular(Lc, K.toarray(), lower=True).T, lower=True)
        A = 0.5 * (A + A.T)
        Aop = A
    else:  # diagonal drag: D^-1/2 K D^-1/2
        s = 1.0 / np.sqrt(np.repeat(mech.gamma, 2))
        Aop = (sp.diags(s) @ K @ sp.diags(s)).tocsr()
    try:
        lam = float(spla.eigsh(Aop, k=1, which="LA", return_eigenvectors=False, tol=1e-10,
                               ncv=min(n, 40))[0])
    except (spla.ArpackNoConvergence, ValueError):
        dense = Aop.toarray() if sp.issparse(Aop) else Aop
        lam = float(np.linalg.eigvalsh(dense)[-1])
    return float(2.0 / lam) if lam > 0 else np.inf


class _Implicit:
    """BDF2 / backward-Euler stepper with a reusable sparse LU factorisation."""

    def __init__(self, mech: Mechanics, twitch, order: int):
        self.m = mech
        self.twitch = twitch
        self.order = order
        self.lu = None
        self.lu_shift = None
        self.n_fact = 0
        self.n_iter = 0
        self.n_halvings = 0
        self.gam = mech.gamma[:, None]
        self.k_diag = np.zeros(2 * mech.M)
        self.k_diag[2 * mech.N:] = np.repeat(mech.k_pillar, 2)

    def _factor(self, U, V, hc, act):
        m = self.m
        d, L, u = m.geometry(U)
        f_el, f_act, f_visc, dfdL = m.tensions(L, u, act, V)
        J = m.jacobian(L, u, f_el + f_act + f_visc, dfdL + m.c / hc, np.repeat(m.gamma, 2) / hc + self.k_diag)
        self.lu = spla.splu(J, permc_spec="COLAMD")
        self.lu_shift = hc
        self.n_fact += 1

    def step(self, U_n, U_nm1, h, h_prev, act):
        """One step of size h from U_n (U_nm1: previous state or None). Returns (U, V) or None."""
        m = self.m
        if self.order == 2 and U_nm1 is not None:
            w = h / h_prev
            a = (1 + w) ** 2 / (1 + 2 * w)
            b = w * w / (1 + 2 * w)
            cB = (1 + w) / (1 + 2 * w)
            Z = a * U_n - b * U_nm1
            U = U_n + w * (U_n - U_nm1)
        else:
            cB = 1.0
            Z = U_n
            U = U_n + (0.0 if U_nm1 is None else (h / h_prev) * (U_n - U_nm1))
        hc = h * cB
        refreshed = False
        if self.lu is None or self.lu_shift != hc:
            self._factor(U, (U - Z) / hc, hc, act)
            refreshed = True
        prev = np.inf
        for _ in range(_MAX_ITER):
            V = (U - Z) / hc
            d, L, u = m.geometry(U)
            f_el, f_act, f_visc, _ = m.tensions(L, u, act, V)
            F = m.node_forces(U, f_el + f_act + f_visc, u)
            R = self.gam * V - F
            delta = self.lu.solve(-R.ravel()).reshape(-1, 2)
            U = U + delta
            self.n_iter += 1
            nd = float(np.max(np.abs(delta)))
            if not np.isfinite(nd):
                return None
            if nd <= _XTOL_UM * (1.0 + float(np.max(np.abs(U)))):
                return U, (U - Z) / hc
            if nd > 0.3 * prev:  # slow (stale Jacobian) or diverging
                if not refreshed:
                    self._factor(U, (U - Z) / hc, hc, act)
                    refreshed = True
                    prev = np.inf
                    continue
                if nd > prev:
                    return None
            prev = nd
        return None

    def advance(self, U_n, U_nm1, t0, t1, h_prev, act1, depth=0):
        """Step from t0 to t1, halving on failure. Returns (U, V, U_before, h_last)."""
        h = t1 - t0
        res = self.step(U_n, U_nm1, h, h_prev, act1)
        if res is not None:
            return res[0], res[1], U_n, h
        if depth >= _MAX_HALVINGS:
            raise SimulationError(
                f"simulate: Newton iterations did not converge at t = {t1:.6g} s even with a step of {h:.3g} s; "
                "check the parameters (e.g. a negative stiffness, or a tension that buckles the network)."
            )
        self.n_halvings += 1
        self.lu = None
        tm = 0.5 * (t0 + t1)
        act_m = _tension_kPa(self.twitch, np.array([tm]), self.m.delay_s)[0] * 1e-3 * self.m.active_area
        Um, Vm, Ub, hl = self.advance(U_n, U_nm1, t0, tm, h_prev, act_m, depth + 1)
        return self.advance(Um, Ub, tm, t1, hl, act1, depth + 1)


def _band(network: Network):
    """Node → DOF numbering and half-bandwidth of the network (cached on the network)."""
    cache = network.__dict__.setdefault("_cache", {})
    key = ("band", network.n_nodes, hash(network.element_i.tobytes()), hash(network.element_j.tobytes()))
    if key not in cache:
        M = network.n_nodes + 2
        ax, pp = network.local_coordinates(network.all_positions_um)
        ax[network.n_nodes] = -np.inf  # left pillar first, right pillar last
        ax[network.n_nodes + 1] = np.inf
        order_key = np.empty(M)
        order_key[np.lexsort((pp, ax))] = np.arange(M)  # column by column, top to bottom
        # the grid's own columns (a tracked grid's columns are not straight: sorted by the axial
        # coordinate they interleave; real 5 × 20 network: half-bandwidth 19 -> 13 DOFs)
        N = network.n_nodes
        grid_key = np.empty(M)
        grid_key[:N] = (np.asarray(network.col, float) * (float(np.max(network.row)) + 1.0 if N else 1.0)
                        + np.asarray(network.row, float))
        grid_key[N] = -np.inf
        grid_key[N + 1] = np.inf
        cache[key] = band_ordering(M, network.element_i, network.element_j, [order_key, grid_key])
    return cache[key]


def simulate(network: Network, params=None, t_s=None, *, backend: str = "auto", element_forces: bool = True,
             _states: dict | None = None) -> SimResult:
    """Simulate the network on the output time base ``t_s`` (s).

    Parameters
    ----------
    network : :class:`Network` (rest geometry; the state at ``t_s[0]``).
    params : :class:`ModelParams` or its ``to_dict()`` (effects included).
    t_s : (T,) strictly increasing output times (s), e.g. ``np.arange(n_frames) / fps``.
    backend : "auto" (compiled numba kernels when available), "numba" or "scipy" (pure
        numpy/scipy reference implementation; same equations and tolerances).
    element_forces : False leaves the (T, E) element force arrays of the result None (a fit
        needs only the motion and the pillar force: ~15 % of a run of the real 5 × 20 network).
    _states : internal: a dict that receives the converged state of every step when the compiled
        implicit kernel ran the whole interval (what :func:`linearised_runs` needs); left empty
        otherwise.

    Returns
    -------
    :class:`SimResult` sampled exactly at ``t_s``.
    """
    if backend not in ("auto", "numba", "scipy"):
        raise InputError(f"simulate: backend must be 'auto', 'numba' or 'scipy', got {backend!r}.")
    use_numba = backend != "scipy" and HAVE_NUMBA
    if backend == "numba" and not HAVE_NUMBA:
        raise InputError("simulate: backend='numba' needs the numba package (pip install numba).")
    if not isinstance(network, Network):
        raise InputError(f"simulate: expected a Network, got {type(network).__name__}.")
    params = _as_params(params)
    if t_s is None:
        raise InputError("simulate: give the output times t_s (s), e.g. np.arange(n_frames) / fps.")
    t = _check_times(t_s)
    if params.rtol is not None and params.integrator == "implicit" and params.dt_s is None:
        return _simulate_to_tolerance(network, params, t, backend, element_forces=element_forces)
    setup = make_setup(network, params)
    mech = Mechanics(network, params, setup)
    M = mech.M
    T = t.size
    info = {"integrator": params.integrator}

    if params.integrator == "explicit":
        dt_crit = _stable_dt(mech, params, t)
        dt = 0.5 * dt_crit if params.dt_s is None else float(params.dt_s)
        steps, out_index = _time_grid(t, dt)
        h_max = float(np.max(np.diff(steps))) if steps.size > 1 else 0.0
        if h_max >= dt_crit:
            raise InputError(
                f"simulate: explicit Euler step {h_max:.3g} s exceeds the stable limit 2γ/λ_max = {dt_crit:.3g} s "
                f"for this network; use integrator='implicit' (stable for any step) or dt_s < {dt_crit:.3g}.",
                param=("model.dt_s", "model.integrator"))
        if h_max > 0.8 * dt_crit:
            warnings.warn(StabilityWarning(
                f"explicit Euler step {h_max:.3g} s is above 80 % of the stable limit {dt_crit:.3g} s; "
                "expect slowly decaying oscillations (use integrator='implicit' or a smaller dt_s).",
                param="model.dt_s"), stacklevel=2)
        if steps.size > 5_000_000:
            raise InputError(
                f"simulate: the explicit integrator would need {steps.size} steps (stable limit {dt_crit:.3g} s); "
                "use integrator='implicit'.", param="model.integrator"
            )
        info.update(dt_s=h_max, dt_stable_s=dt_crit)
    else:
        dt = params.max_dt_s if params.dt_s is None else float(params.dt_s)
        steps, out_index = _time_grid(t, dt)
        info.update(dt_s=float(np.max(np.diff(steps))) if steps.size > 1 else 0.0, order=params.implicit_order)

    act = _tension_kPa(params.twitch, steps, mech.delay_s) * 1e-3 * mech.active_area[None, :]  # (S, Ea) µN
    U_out = np.zeros((T, M, 2))
    V_out = np.zeros((T, M, 2))
    is_out = np.zeros(steps.size, bool)
    is_out[out_index] = True
    slot = np.cumsum(is_out) - 1

    U = np.zeros((M, 2))
    if use_numba:
        dof0, bw = _band(network)
        kargs = (np.ascontiguousarray(steps), np.ascontiguousarray(act), mech.active_idx.astype(np.int64),
                 np.ascontiguousarray(mech.d0), mech.i.astype(np.int64), mech.j.astype(np.int64),
                 mech.L0.astype(float), mech.EA.astype(float), float(mech.beta), mech.c.astype(float),
                 mech.gamma.astype(float), mech.k_pillar.astype(float), int(mech.N))
        info["backend"] = "numba"
    else:
        info["backend"] = "scipy"
    if params.integrator == "explicit" and use_numba:
        fail = explicit_run(*kargs, dof0, bw, is_out, slot, U_out, V_out)
        if fail >= 0:
            raise SimulationError(f"simulate: the damping matrix is not positive definite at step {fail}.")
        info.update(n_steps=int(steps.size - 1))
    elif params.integrator == "explicit":
        D_lu = None
        for s in range(steps.size):
            d, L, u = mech.geometry(U)
            f_el, f_act, _, _ = mech.tensions(L, u, act[s])
            F = mech.node_forces(U, f_el + f_act, u)
            if mech.has_dashpots:
                D_lu = spla.splu(mech.damping_matrix(U), permc_spec="COLAMD")
                V = D_lu.solve(F.ravel()).reshape(M, 2)
            else:
                V = F / mech.gamma[:, None]
            if is_out[s]:
                U_out[slot[s]] = U
                V_out[slot[s]] = V
            if s + 1 < steps.size:
                U = U + (steps[s + 1] - steps[s]) * V
        info.update(n_steps=int(steps.size - 1))
    else:
        stepper = _Implicit(mech, params.twitch, params.implicit_order)
        U_prev, h_prev = None, None
        start = 0
        if use_numba:
            sU, sUp, sh = np.zeros((M, 2)), np.zeros((M, 2)), np.zeros(1)
            stats = np.zeros(2, np.int64)
            U_all = np.zeros((steps.size if _states is not None else 0, M, 2))
            fail = implicit_run(*kargs, int(params.implicit_order), dof0, bw, is_out, slot, U_out, V_out,
                                sU, sUp, sh, stats, _XTOL_UM, _MAX_ITER, U_all)
            stepper.n_iter += int(stats[0])
            stepper.n_fact += int(stats[1])
            if fail < 0:
                start = steps.size - 1
                if _states is not None:
                    _states.update(mech=mech, setup=setup, steps=steps, out_index=out_index, is_out=is_out, slot=slot,
                                   act=act, kargs=kargs, dof0=dof0, bw=bw, U_all=U_all, U_out=U_out.copy(),
                                   V_out=V_out.copy(), order=int(params.implicit_order), t=t,
                                   params=params)
            else:  # hand the rest to the scipy stepper (step halving)
                start = int(fail)
                U = sU
                if sh[0] > 0:
                    U_prev, h_prev = sUp, float(sh[0])
                info["fallback_at_step"] = start
        for s in range(start, steps.size - 1):
            try:
                U_new, V_new, U_before, h_last = stepper.advance(U, U_prev, steps[s], steps[s + 1], h_prev, act[s + 1])
            except SimulationError as exc:
                peak = float(np.max(act / np.maximum(mech.active_area, 1e-300) * 1e3)) if act.size else 0.0
                raise SimulationError(
                    f"{exc} Peak active tension {peak:.3g} kPa vs E = {params.E_kPa:.3g} kPa: if the tension "
                    "approaches E the Hill elements collapse; increase E_kPa or lower the twitch peak."
                ) from None
            U_prev, U, h_prev = U_before, U_new, h_last
            if is_out[s + 1]:
                U_out[slot[s + 1]] = U
                V_out[slot[s + 1]] = V_new
        if mech.has_dashpots:  # consistent initial velocity for the output at t_s[0]
            d, L, u = mech.geometry(U_out[0])
            f_el, f_act, _, _ = mech.tensions(L, u, act[0])
            F = mech.node_forces(U_out[0], f_el + f_act, u)
            V_out[0] = spla.spsolve(mech.damping_matrix(U_out[0]), F.ravel()).reshape(M, 2)
        info.update(n_steps=int(steps.size - 1), newton_iterations=stepper.n_iter,
                    factorisations=stepper.n_fact, halvings=stepper.n_halvings)

    return _assemble(network, params, mech, t, U_out, V_out, act[out_index], info, element_forces)


def _tangent_threads() -> int:
    """Threads for :func:`linearised_runs` (the variants split between them): the usable cores."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def _same(a, b) -> bool:
    try:
        return a is b or bool(a == b)
    except Exception:  # e.g. a twitch holding arrays
        return False


def linearised_runs(network: Network, states: dict, variants: list, exact: bool = True) -> list:
    """First-order (tangent-linear) predictions of :func:`simulate` for parameter sets near the
    one whose converged states ``states`` holds (filled by ``simulate(..., _states={})``).

    For every variant the kernel's arrays (active tension at every step, EA, stiffening, dashpots,
    drag, pillar springs) are rebuilt from the effects — cheap, no integration — and their change
    from the base is propagated through the implicit steps by :func:`._kernels.tangent_run`,
    which reuses one factorisation per step for all variants: U(p') ≈ U(p) + dU/dp·(p' − p).
    The output mapping (pillar top gain, drift, the stiffness that turns deflection into force)
    is evaluated at the variant's own parameters. A variant that is not a compiled implicit run
    on the same steps and rest geometry, or (``exact``) whose Newton iterations from the linear
    response do not converge, is None; all are None when the tangent system fails.

    ``exact`` (default): the linear response only starts Newton iterations on every variant's
    own step equations (the shared factorisation as the Newton matrix, the tolerance of
    :func:`simulate`), so each result is the run a simulation of the variant gives, to that
    tolerance — a finite-difference Jacobian column from it equals the usual one, at a fraction
    of the cost. False: the first-order prediction alone (cheaper; differs from a run by the
    second-order term of the step).

    Returns a list of :class:`SimResult` (no element forces) or None per variant.
    """
    mech0 = states["mech"]
    steps = states["steps"]
    p0 = states["params"]
    setup0 = states["setup"]
    E, M = mech0.i.size, mech0.M
    area0 = np.zeros(E)
    area0[mech0.active_idx] = mech0.active_area
    keep, arrays = [], []
    for params in variants:
        params = _as_params(params)
        if (params.integrator != "implicit" or params.rtol is not None or params.dt_s is not None
                or params.max_dt_s != p0.max_dt_s or params.implicit_order != states["order"]):
            keep.append(None)
            continue
        setup = make_setup(network, params)
        mech = Mechanics(network, params, setup)
        if mech.i.size != E or not np.array_equal(mech.d0, mech0.d0):
            keep.append(None)
            continue
        keep.append(len(arrays))
        area = np.zeros(E)
        area[mech.active_idx] = mech.active_area
        same_timing = _same(params.twitch, p0.twitch) and np.array_equal(setup.delay_s, setup0.delay_s)
        arrays.append((params, mech, area, same_timing))
    out = [None] * len(variants)
    if not arrays:
        return out
    P = len(arrays)
    n_gen = sum(1 for a in arrays if not a[3])
    tens = np.zeros((steps.size, E))
    if any(a[3] and np.any(a[2] != area0) for a in arrays):  # per-area tension of every element, base timing
        tens = _tension_kPa(p0.twitch, steps, setup0.delay_s) * 1e-3
    act0 = np.zeros((steps.size, E))
    act0[:, mech0.active_idx] = states["act"]
    # the timing variants' tension changes, one contiguous (S, E) block per variant (written and
    # gathered as the kernel's (S, E, G) array without strided passes over the whole)
    dact_g = np.empty((max(n_gen, 1), steps.size, E))
    gen = np.full(P, -1, np.int64)
    darea = np.zeros((E, P))
    dEA = np.empty((E, P))
    beta_p = np.empty(P)
    dc = np.empty((E, P))
    dgamma = np.empty((M, P))
    dkpil = np.empty((2, P))
    g = 0
    for q, (params, mech, area, same_timing) in enumerate(arrays):
        if same_timing:
            darea[:, q] = area - area0
        else:
            act = np.zeros((steps.size, E))
            if mech.active_idx.size:
                act[:, mech.active_idx] = (_tension_kPa(params.twitch, steps, mech.delay_s) * 1e-3
                                           * mech.active_area[None, :])
            np.subtract(act, act0, out=dact_g[g])
            gen[q] = g
            g += 1
        dEA[:, q] = mech.EA - mech0.EA
        beta_p[q] = mech.beta
        dc[:, q] = mech.c - mech0.c
        dgamma[:, q] = mech.gamma - mech0.gamma
        dkpil[:, q] = mech.k_pillar - mech0.k_pillar
    T = states["U_out"].shape[0]
    parts: dict = {}  # first column of a kernel call -> its (T, M, 2, columns) response
    col_ok = np.ones(P, bool)
    n_iter: list = []

    def run(cols):  # the variants ``cols`` (a slice): one kernel call (it releases the GIL)
        g = gen[cols]
        used = sorted({int(k) for k in g if k >= 0})
        remap = np.full(max(n_gen, 1), -1, np.int64)
        remap[used] = np.arange(len(used))
        part = np.zeros((T, M, 2, g.size))
        ok_part = np.ones(g.size, bool)
        stats = np.zeros(2, np.int64)
        c = np.ascontiguousarray
        if used:  # (S, E, len(used)), C order (a slice's timing variants are consecutive blocks)
            block = dact_g[used[0]:used[-1] + 1] if used[-1] - used[0] + 1 == len(used) else dact_g[used]
            dact = np.ascontiguousarray(block.transpose(1, 2, 0))
        else:  # not read (no column has a timing change): a placeholder of the same type as ever
            dact = np.zeros((steps.size, E, max(n_gen, 1)))[:, :, :1]
        ok = tangent_run(steps, states["U_all"], *states["kargs"][1:], states["order"], states["dof0"], states["bw"],
                         states["is_out"], states["slot"], tens, c(darea[:, cols]),
                         dact, np.where(g >= 0, remap[np.maximum(g, 0)], -1),
                         c(dEA[:, cols]), c(beta_p[cols]), c(dc[:, cols]), c(dgamma[:, cols]), c(dkpil[:, cols]), part,
                         _XTOL_UM if exact else 0.0, _MAX_ITER, ok_part, stats)
        parts[cols.start] = part
        col_ok[cols] = ok_part
        n_iter.append((int(stats[0]), int(stats[1])))
        return ok

    # a few variants: one call (each call factorises once per step)
    n_threads = min(_tangent_threads(), max(1, P // _MIN_VARIANTS_PER_THREAD))
    if n_threads <= 1:
        oks = [run(slice(0, P))]
    else:
        from concurrent.futures import ThreadPoolExecutor  # noqa: PLC0415

        edges = np.linspace(0, P, n_threads + 1).round().astype(int)
        with ThreadPoolExecutor(max_workers=n_threads) as ex:
            oks = list(ex.map(run, [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]))
    if not all(oks):
        return out
    t = states["t"]
    info = {"integrator": "implicit", "backend": "numba", "linearised": not exact, "from_tangent": True,
            "newton_iterations": sum(i for i, _ in n_iter), "newton_column_iterations": sum(c for _, c in n_iter)}
    starts = sorted(parts)
    for v, q in enumerate(keep):
        if q is None or not col_ok[q]:
            continue
        params, mech, area, _ = arrays[q]
        first = starts[int(np.searchsorted(starts, q, side="right")) - 1]
        U_out = states["U_out"] + parts[first][..., q - first]
        out[v] = _assemble(network, params, mech, t, U_out, states["V_out"], None, dict(info), False)
    return out


def _simulate_to_tolerance(network, params, t, backend, max_halvings: int = 10, element_forces: bool = True) -> SimResult:
    """Halve the step from ``max_dt_s`` until the Richardson error estimate meets ``rtol``."""
    p = params
    order = params.implicit_order
    dt = float(params.max_dt_s)
    coarse = simulate(network, p.replace(rtol=None, dt_s=dt), t, backend=backend, element_forces=element_forces)
    for _ in range(max_halvings):
        fine = simulate(network, p.replace(rtol=None, dt_s=dt / 2), t, backend=backend, element_forces=element_forces)
        err = float(np.max(np.abs(fine.positions_um - coarse.positions_um))) / (2.0**order - 1.0)
        scale = float(np.max(np.abs(fine.displacement_um))) if fine.displacement_um.size else 0.0
        if err <= params.rtol * max(scale, 1e-12):
            fine.info.update(error_estimate_um=err, rtol=params.rtol)
            fine.params = params
            return fine
        dt /= 2
        coarse = fine
    raise SimulationError(
        f"simulate: could not reach rtol = {params.rtol:g} with steps down to {dt:.3g} s "
        f"(error estimate {err:.3g} µm); loosen rtol."
    )


def _assemble(network, params, mech: Mechanics, t, U_out, V_out, act_out, info, element_forces=True) -> SimResult:
    N, M = mech.N, mech.M
    T = t.size
    E = mech.i.size
    passive = active = viscous = None
    if element_forces:  # element forces at the output times, vectorised over time
        d = mech.d0[None] + (U_out[:, mech.j] - U_out[:, mech.i])
        L = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
        u = d / L[..., None]
        from .forces import stiffening

        g, _ = stiffening(L / mech.L0[None] - 1.0, mech.beta)
        passive = mech.EA[None] * g
        active = np.zeros((T, E))
        active[:, mech.active_idx] = act_out
        if mech.has_dashpots:
            dV = V_out[:, mech.j] - V_out[:, mech.i]
            viscous = mech.c[None] * np.einsum("tei,tei->te", u, dV)
        else:
            viscous = np.zeros((T, E))
    drift = (t - t[0])[:, None] * mech.drift_um_s[None, :]
    axis = network.axis_yx
    # the tracked pillar tops: the attachment points' motion × the cantilever's top gain, + drift
    pdisp = U_out[:, N:] * mech.top_gain[None, :, None] + drift[:, None, :]
    defl_l = pdisp[:, 0] @ axis
    defl_r = -(pdisp[:, 1] @ axis)
    kl, kr = mech.k_top
    # rest positions + displacement + drift, the drift added along rows of 2N (y, x) values (the
    # same sums; a broadcast over the (N, 2) axes runs an inner loop of 2 values per node)
    positions = network.positions_um[None] + U_out[:, :N]
    positions = (positions.reshape(T, 2 * N) + np.tile(drift, N)).reshape(T, N, 2)
    return SimResult(
        time_s=t.copy(),
        positions_um=positions,
        pillar_displacement_um=pdisp,
        deflection_left_um=defl_l, deflection_right_um=defl_r,
        force_left_uN=kl * defl_l, force_right_uN=kr * defl_r,
        element_active_force_uN=active, element_passive_force_uN=passive, element_viscous_force_uN=viscous,
        drift_um=drift, stiffness_left_uN_per_um=float(kl), stiffness_right_uN_per_um=float(kr),
        network=network, params=params, info=info, top_gain=mech.top_gain.copy(),
        attachment_stiffness_uN_per_um=mech.k_pillar.copy(),
    )
