"""numba kernels: whole-run BDF2/backward-Euler and forward-Euler integration of the network.

Same equations, tolerances and factorisation-reuse strategy as the scipy path in
:mod:`.integrate` (which remains the fallback and the reference), but the Newton iterations,
element forces and the linear algebra run in compiled code: the Jacobian is symmetric, so it
is stored as a band matrix (nodes renumbered by reverse Cuthill–McKee) and factorised by a
banded Cholesky decomposition, O(n·b²) instead of a general sparse LU. A non-positive pivot
(a network that buckles under compression) or a Newton failure stops the kernel and hands the
remaining steps to the scipy stepper, which can halve steps.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import reverse_cuthill_mckee

try:
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a declared dependency
    HAVE_NUMBA = False


def band_ordering(n_nodes_total: int, ei: np.ndarray, ej: np.ndarray, axial=None):
    """(first DOF of every node (M,), half-bandwidth b) of the best node order: reverse
    Cuthill–McKee, or sorting by ``axial`` (one (M,) sort key, e.g. the coordinate along the
    axis, or a list of candidate keys, e.g. also the grid's column-major index)."""
    M = n_nodes_total
    A = sp.coo_matrix((np.ones(ei.size), (ei, ej)), shape=(M, M)).tocsr()
    A = A + A.T + sp.identity(M, format="csr")
    perms = [reverse_cuthill_mckee(A.tocsr(), symmetric_mode=True)]
    if axial is not None:
        keys = axial if isinstance(axial, (list, tuple)) else [axial]
        perms += [np.argsort(np.asarray(k, float), kind="stable") for k in keys]
    best = None
    for perm in perms:
        rank = np.empty(M, dtype=np.int64)
        rank[perm] = np.arange(M)
        dof0 = 2 * rank
        bw = int(np.max(np.abs(dof0[ei] - dof0[ej]))) + 1 if ei.size else 1
        if best is None or bw < best[1]:
            best = (dof0.astype(np.int64), max(bw, 1))
    return best


if HAVE_NUMBA:
    _jit = numba.njit(cache=True, fastmath=False, nogil=True)
else:  # pragma: no cover
    def _jit(f):
        return f


@_jit
def _chol_band(B, b):
    """In-place banded Cholesky of the lower band B[i, k] = A[i, i−k]; False on a non-positive pivot."""
    n = B.shape[0]
    for j in range(n):
        s = B[j, 0]
        for k in range(1, min(b, j) + 1):
            s -= B[j, k] * B[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        B[j, 0] = d
        for i in range(j + 1, min(n, j + b + 1)):
            s = B[i, i - j]
            lo = max(0, i - b)
            for k in range(lo, j):
                s -= B[i, i - k] * B[j, j - k]
            B[i, i - j] = s / d
    return True


@_jit
def _solve_band(L, b, r, x):
    n = L.shape[0]
    for i in range(n):
        s = r[i]
        for k in range(max(0, i - b), i):
            s -= L[i, i - k] * x[k]
        x[i] = s / L[i, 0]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, min(n - 1, i + b) + 1):
            s -= L[k, k - i] * x[k]
        x[i] = s / L[i, 0]


@_jit
def _g(eps, beta):
    """g(ε) = expm1(β ε)/β and g'(ε) = exp(β ε) (one transcendental; series for small β ε)."""
    if beta == 0.0:
        return eps, 1.0
    x = beta * eps
    if abs(x) < 1e-4:
        return eps * (1.0 + x * (0.5 + x * (1.0 / 6.0 + x / 24.0))), 1.0 + x * (1.0 + x * (0.5 + x / 6.0))
    em = np.expm1(x)
    return em / beta, 1.0 + em


@_jit
def _forces(U, V, use_v, d0, ei, ej, L0, EA, beta, c, act_full, kpil, N, F, ftot, L, u, dfdL):
    """Node forces F (M, 2) and per-element total tension, length, direction and ∂f_el/∂L."""
    M = U.shape[0]
    for m in range(M):
        F[m, 0] = 0.0
        F[m, 1] = 0.0
    E = ei.size
    for e in range(E):
        i = ei[e]
        j = ej[e]
        dy = d0[e, 0] + U[j, 0] - U[i, 0]
        dx = d0[e, 1] + U[j, 1] - U[i, 1]
        Le = np.sqrt(dy * dy + dx * dx)
        uy = dy / Le
        ux = dx / Le
        g, gp = _g(Le / L0[e] - 1.0, beta)
        f = EA[e] * g + act_full[e]
        if use_v and c[e] != 0.0:
            f += c[e] * (uy * (V[j, 0] - V[i, 0]) + ux * (V[j, 1] - V[i, 1]))
        F[i, 0] += f * uy
        F[i, 1] += f * ux
        F[j, 0] -= f * uy
        F[j, 1] -= f * ux
        ftot[e] = f
        L[e] = Le
        u[e, 0] = uy
        u[e, 1] = ux
        dfdL[e] = EA[e] * gp / L0[e]
    F[N, 0] -= kpil[0] * U[N, 0]
    F[N, 1] -= kpil[0] * U[N, 1]
    F[N + 1, 0] -= kpil[1] * U[N + 1, 0]
    F[N + 1, 1] -= kpil[1] * U[N + 1, 1]


@_jit
def _assemble_band(Bm, b, dof0, ei, ej, ftot, L, u, axial, diag):
    """Lower band of Σ_e [axial·u uᵀ + f/L·(I − u uᵀ)] + diag(diag)."""
    n = Bm.shape[0]
    for r in range(n):
        for k in range(b + 1):
            Bm[r, k] = 0.0
        Bm[r, 0] = diag[r]
    K = np.empty((2, 2))
    for e in range(ei.size):
        geo = ftot[e] / L[e]
        ax = axial[e] - geo
        uy = u[e, 0]
        ux = u[e, 1]
        K[0, 0] = ax * uy * uy + geo
        K[0, 1] = ax * uy * ux
        K[1, 0] = K[0, 1]
        K[1, 1] = ax * ux * ux + geo
        pi = dof0[ei[e]]
        pj = dof0[ej[e]]
        for p in (pi, pj):  # diagonal blocks (lower part)
            Bm[p, 0] += K[0, 0]
            Bm[p + 1, 1] += K[1, 0]
            Bm[p + 1, 0] += K[1, 1]
        for a in range(2):
            for bb in range(2):
                r = pi + a
                cc = pj + bb
                if r < cc:
                    r, cc = cc, r
                Bm[r, r - cc] -= K[a, bb]


@_jit
def _scatter(vec, dof0, out):
    """Node array (M, 2) -> DOF vector in band order."""
    for m in range(vec.shape[0]):
        out[dof0[m]] = vec[m, 0]
        out[dof0[m] + 1] = vec[m, 1]


@_jit
def _gather(vec, dof0, out):
    for m in range(out.shape[0]):
        out[m, 0] = vec[dof0[m]]
        out[m, 1] = vec[dof0[m] + 1]


@_jit
def implicit_run(steps, act, active_idx, d0, ei, ej, L0, EA, beta, c, gamma, kpil, N, order,
                 dof0, b, is_out, slot, U_out, V_out, state_U, state_Up, state_h, stats, xtol, max_iter, U_all):
    """Integrate all steps; returns the index of the first step that failed, or −1.

    ``state_U``/``state_Up`` (M, 2) and ``state_h`` (1,) hold the current/previous state and the
    previous step on return (the starting point for a fallback). ``stats``: [iterations, factorisations].
    ``U_all``: (S, M, 2) receives the state at every step (for :func:`tangent_run`), or (0, M, 2).
    """
    M = gamma.size
    n = 2 * M
    E = ei.size
    Bm = np.zeros((n, b + 1))
    F = np.zeros((M, 2))
    ftot = np.zeros(E)
    L = np.zeros(E)
    u = np.zeros((E, 2))
    dfdL = np.zeros(E)
    axial = np.zeros(E)
    diag = np.zeros(n)
    act_full = np.zeros(E)
    rvec = np.zeros(n)
    xvec = np.zeros(n)
    delta = np.zeros((M, 2))
    U = state_U.copy()
    Up = state_Up.copy()
    Upp = np.zeros_like(Up)
    n_hist = 0  # number of previous states available (0, 1, 2)
    h_pp = 1.0
    Z = np.zeros((M, 2))
    V = np.zeros((M, 2))
    have_prev = False
    h_prev = 1.0
    lu_shift = -1.0
    has_fact = False
    any_c = False
    for e in range(E):
        if c[e] != 0.0:
            any_c = True
    S = steps.size
    keep = U_all.shape[0] == S
    if keep:
        U_all[0] = U
    for s in range(S - 1):
        h = steps[s + 1] - steps[s]
        for e in range(E):
            act_full[e] = 0.0
        for q in range(active_idx.size):
            act_full[active_idx[q]] = act[s + 1, q]
        if order == 2 and have_prev:
            w = h / h_prev
            a = (1.0 + w) ** 2 / (1.0 + 2.0 * w)
            bb = w * w / (1.0 + 2.0 * w)
            cB = (1.0 + w) / (1.0 + 2.0 * w)
        else:
            w = h / h_prev if have_prev else 0.0
            a = 1.0
            bb = 0.0
            cB = 1.0
        hc = h * cB
        Unew = np.empty((M, 2))
        for m in range(M):
            for k in range(2):
                Z[m, k] = a * U[m, k] - bb * Up[m, k]
                if n_hist >= 2:
                    # quadratic extrapolation through t_{n-2}, t_{n-1}, t_n (Lagrange, variable steps)
                    tq = h_prev + h  # t_{n+1} - t_{n-1}
                    t3 = h_pp + h_prev + h  # t_{n+1} - t_{n-2}
                    l0 = tq * t3 / (h_prev * (h_prev + h_pp))
                    l1 = -h * t3 / (h_prev * h_pp)
                    l2 = h * tq / ((h_prev + h_pp) * h_pp)
                    Unew[m, k] = l0 * U[m, k] + l1 * Up[m, k] + l2 * Upp[m, k]
                elif have_prev:
                    Unew[m, k] = U[m, k] + w * (U[m, k] - Up[m, k])
                else:
                    Unew[m, k] = U[m, k]
        refreshed = False
        prev = np.inf
        converged = False
        for it in range(max_iter):
            for m in range(M):
                for k in range(2):
                    V[m, k] = (Unew[m, k] - Z[m, k]) / hc
            _forces(Unew, V, any_c, d0, ei, ej, L0, EA, beta, c, act_full, kpil, N, F, ftot, L, u, dfdL)
            if (not has_fact) or lu_shift != hc:
                for e in range(E):
                    axial[e] = dfdL[e] + c[e] / hc
                for m in range(M):
                    g = gamma[m] / hc
                    kp = 0.0
                    if m == N:
                        kp = kpil[0]
                    elif m == N + 1:
                        kp = kpil[1]
                    diag[dof0[m]] = g + kp
                    diag[dof0[m] + 1] = g + kp
                _assemble_band(Bm, b, dof0, ei, ej, ftot, L, u, axial, diag)
                stats[1] += 1
                if not _chol_band(Bm, b):
                    state_U[:] = U
                    state_Up[:] = Up
                    state_h[0] = h_prev if have_prev else 0.0
                    return s
                has_fact = True
                lu_shift = hc
                refreshed = True
            for m in range(M):
                for k in range(2):
                    delta[m, k] = F[m, k] - gamma[m] * V[m, k]  # = −R
            _scatter(delta, dof0, rvec)
            _solve_band(Bm, b, rvec, xvec)
            _gather(xvec, dof0, delta)
            nd = 0.0
            nu = 0.0
            for m in range(M):
                for k in range(2):
                    Unew[m, k] += delta[m, k]
                    if abs(delta[m, k]) > nd:
                        nd = abs(delta[m, k])
                    if abs(Unew[m, k]) > nu:
                        nu = abs(Unew[m, k])
            stats[0] += 1
            if not np.isfinite(nd):
                break
            if nd <= xtol * (1.0 + nu):
                converged = True
                break
            if nd > 0.3 * prev:
                if not refreshed:
                    has_fact = False  # refactor at the current iterate next iteration
                    prev = np.inf
                    continue
                if nd > prev:
                    break
            prev = nd
        if not converged:
            state_U[:] = U
            state_Up[:] = Up
            state_h[0] = h_prev if have_prev else 0.0
            return s
        for m in range(M):
            for k in range(2):
                V[m, k] = (Unew[m, k] - Z[m, k]) / hc
        Upp[:] = Up
        Up[:] = U
        U[:] = Unew
        n_hist = min(n_hist + 1, 2) if have_prev else 1
        have_prev = True
        h_pp = h_prev
        h_prev = h
        if keep:
            U_all[s + 1] = U
        if is_out[s + 1]:
            U_out[slot[s + 1]] = U
            V_out[slot[s + 1]] = V
    state_U[:] = U
    state_Up[:] = Up
    state_h[0] = h_prev
    return -1


@_jit
def _solve_band_multi(L, b, X):
    """Solve L·Lᵀ·X = X in place for all columns of X (n, P) (the columns innermost: vectorised)."""
    n = L.shape[0]
    P = X.shape[1]
    for i in range(n):
        for k in range(max(0, i - b), i):
            l = L[i, i - k]
            for p in range(P):
                X[i, p] -= l * X[k, p]
        d = 1.0 / L[i, 0]
        for p in range(P):
            X[i, p] *= d
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, min(n - 1, i + b) + 1):
            l = L[k, k - i]
            for p in range(P):
                X[i, p] -= l * X[k, p]
        d = 1.0 / L[i, 0]
        for p in range(P):
            X[i, p] *= d


@_jit
def tangent_run(steps, U_all, act, active_idx, d0, ei, ej, L0, EA, beta, c, gamma, kpil, N, order,
                dof0, b, is_out, slot, tens, darea, dact, gen, dEA, beta_p, dc, dgamma, dkpil, dU_out,
                xtol, max_iter, col_ok, stats):
    """Forward sensitivities of an :func:`implicit_run` along its converged states ``U_all``.

    Every step solves R(U_{n+1}; U_n, U_{n−1}, p) = 0 (R = Γ·V − F, V = (U_{n+1} − Z)/(h·c),
    Z = a·U_n − b·U_{n−1}); its tangent is J·dU_{n+1} = −(∂R/∂Z·dZ + ∂R/∂p·Δp) with J = ∂R/∂U
    at the converged state, factorised once per step (banded Cholesky of the symmetric part;
    the dashpots' non-symmetric part, ∂(c·u·(u·Δv))/∂u, is resolved by fixed-point refinement)
    and shared by all P columns (solved together, the columns innermost).

    The P parameter changes are changes of the kernel's arrays (the columns last): active
    tension ``tens`` (S, E) (µN per µm² of active area, the base timing) × ``darea`` (E, P), plus
    ``dact`` (S, E, G) for the columns ``gen`` (P,) ≥ 0 whose timing changes (−1: none);
    ``dEA`` (E, P), ``beta_p`` (P,) the strain-stiffening exponent (value, not change), ``dc``
    (E, P), ``dgamma`` (M, P), ``dkpil`` (2, P). The elastic force change EA'·g(ε, β') −
    EA·g(ε, β) is evaluated exactly at the converged strain. ``dU_out`` (T, M, 2, P) receives
    the responses at the output steps (zero at the first: the network starts at rest).

    ``xtol`` > 0 makes the responses exact instead of first-order: at every step the linear
    response is the start of Newton iterations on each variant's own nonlinear step equations
    (its own history, the same tolerance test as :func:`implicit_run`: max|ΔU| ≤ xtol·(1 +
    max|U|)), with the shared factorisation as the Newton matrix; the variants then are the
    runs a simulation of each would give, to its Newton tolerance. Each variant stops when its
    own test passes, so its result does not depend on which variants share the call. ``xtol`` ≤ 0: first order.
    ``stats`` (2,) counts the Newton iterations and the variants' iterations (their sum). A variant whose iterations do not converge
    within ``max_iter`` at some step is marked False
    in ``col_ok`` (P,) and dropped (the caller simulates it). Returns False when the tangent
    matrix is not positive definite (all variants then fall back to simulations).
    """
    M = gamma.size
    n = 2 * M
    E = ei.size
    P = dEA.shape[1]
    S = steps.size
    Bm = np.zeros((n, b + 1))
    F = np.zeros((M, 2))
    ftot = np.zeros(E)
    L = np.zeros(E)
    u = np.zeros((E, 2))
    dfdL = np.zeros(E)
    axial = np.zeros(E)
    diag = np.zeros(n)
    act_full = np.zeros(E)
    g0 = np.zeros(E)
    dvu = np.zeros(E)
    dvp = np.zeros((E, 2))  # the element's relative velocity across its direction
    res = np.zeros((n, P))
    X = np.zeros((n, P))
    Xo = np.zeros((n, P))
    dZ = np.zeros((n, P))
    dUn = np.zeros((n, P))
    dUp = np.zeros((n, P))
    df = np.zeros(P)
    q = np.zeros(P)
    Ra = np.zeros((n, P))  # the live variants' Newton residuals / steps (compacted)
    live = np.zeros(P, np.int64)
    Xa = np.zeros((n, P))
    Ya = np.zeros((n, P))
    gama = np.zeros((n, P))
    EAa = np.zeros((E, P))
    acta = np.zeros((E, P))
    cva = np.zeros((E, P))
    kpa = np.zeros((2, P))
    bta = np.zeros(P)
    ndp = np.zeros(P)
    nup = np.zeros(P)
    # the variants' own arrays (Newton iterations of the exact mode)
    Xl = np.zeros((n, P))
    Cn = np.zeros((n, P))
    EAv = np.empty((E, P))
    cv = np.empty((E, P))
    gamv = np.empty((n, P))
    kpv = np.empty((2, P))
    linear = beta == 0.0
    for p in range(P):
        if beta_p[p] != 0.0:
            linear = False
        kpv[0, p] = kpil[0] + dkpil[0, p]
        kpv[1, p] = kpil[1] + dkpil[1, p]
    for e in range(E):
        for p in range(P):
            EAv[e, p] = EA[e] + dEA[e, p]
            cv[e, p] = c[e] + dc[e, p]
    for m in range(M):
        for k in range(2):
            for p in range(P):
                gamv[dof0[m] + k, p] = gamma[m] + dgamma[m, p]
    Z = np.zeros((M, 2))
    V = np.zeros((M, 2))
    any_c = False
    for e in range(E):
        if c[e] != 0.0:
            any_c = True
    any_dc = any_c
    for e in range(E):
        for p in range(P):
            if dc[e, p] != 0.0:
                any_dc = True
    any_el = np.zeros(E, np.bool_)
    for e in range(E):
        for p in range(P):
            if dEA[e, p] != 0.0 or beta_p[p] != beta:
                any_el[e] = True
    have_prev = False
    h_prev = 1.0
    for s in range(S - 1):
        h = steps[s + 1] - steps[s]
        for e in range(E):
            act_full[e] = 0.0
        for k in range(active_idx.size):
            act_full[active_idx[k]] = act[s + 1, k]
        if order == 2 and have_prev:
            w = h / h_prev
            a = (1.0 + w) ** 2 / (1.0 + 2.0 * w)
            bb = w * w / (1.0 + 2.0 * w)
            cB = (1.0 + w) / (1.0 + 2.0 * w)
        else:
            a = 1.0
            bb = 0.0
            cB = 1.0
        hc = h * cB
        for m in range(M):
            for k in range(2):
                Z[m, k] = a * U_all[s, m, k] - (bb * U_all[s - 1, m, k] if bb != 0.0 else 0.0)
                V[m, k] = (U_all[s + 1, m, k] - Z[m, k]) / hc
        Unew = U_all[s + 1]
        _forces(Unew, V, any_c, d0, ei, ej, L0, EA, beta, c, act_full, kpil, N, F, ftot, L, u, dfdL)
        for e in range(E):
            axial[e] = dfdL[e] + c[e] / hc
            g0[e] = _g(L[e] / L0[e] - 1.0, beta)[0]
            i = ei[e]
            j = ej[e]
            vy = V[j, 0] - V[i, 0]
            vx = V[j, 1] - V[i, 1]
            dvu[e] = u[e, 0] * vy + u[e, 1] * vx
            dvp[e, 0] = vy - dvu[e] * u[e, 0]
            dvp[e, 1] = vx - dvu[e] * u[e, 1]
        for m in range(M):
            kp = 0.0
            if m == N:
                kp = kpil[0]
            elif m == N + 1:
                kp = kpil[1]
            diag[dof0[m]] = gamma[m] / hc + kp
            diag[dof0[m] + 1] = gamma[m] / hc + kp
        _assemble_band(Bm, b, dof0, ei, ej, ftot, L, u, axial, diag)
        if not _chol_band(Bm, b):
            return False
        # right-hand sides −δR of all columns
        for r in range(n):
            for p in range(P):
                dZ[r, p] = a * dUn[r, p] - bb * dUp[r, p]
        for m in range(M):
            g = gamma[m] / hc
            for k in range(2):
                r = dof0[m] + k
                vmk = V[m, k]
                for p in range(P):
                    res[r, p] = g * dZ[r, p] - dgamma[m, p] * vmk
        for side in range(2):
            for k in range(2):
                r = dof0[N + side] + k
                um = Unew[N + side, k]
                for p in range(P):
                    res[r, p] -= dkpil[side, p] * um
        for e in range(E):
            i = ei[e]
            j = ej[e]
            te = tens[s + 1, e]
            for p in range(P):
                df[p] = te * darea[e, p]
                if gen[p] >= 0:
                    df[p] += dact[s + 1, e, gen[p]]
            if any_el[e]:
                eps = L[e] / L0[e] - 1.0
                for p in range(P):
                    if dEA[e, p] != 0.0 or beta_p[p] != beta:
                        df[p] += (EA[e] + dEA[e, p]) * _g(eps, beta_p[p])[0] - EA[e] * g0[e]
            if any_dc:
                ri = dof0[i]
                rj = dof0[j]
                for p in range(P):
                    df[p] += dc[e, p] * dvu[e]
                    if c[e] != 0.0:
                        df[p] -= c[e] / hc * (u[e, 0] * (dZ[rj, p] - dZ[ri, p]) + u[e, 1] * (dZ[rj + 1, p] - dZ[ri + 1, p]))
            for k in range(2):
                ri = dof0[i] + k
                rj = dof0[j] + k
                uk = u[e, k]
                for p in range(P):
                    res[ri, p] += df[p] * uk
                    res[rj, p] -= df[p] * uk
        for r in range(n):
            for p in range(P):
                X[r, p] = res[r, p]
        _solve_band_multi(Bm, b, X)
        if any_c:  # the non-symmetric dashpot term N·X, moved to the right-hand side
            ok = False
            for it in range(200):
                for r in range(n):
                    for p in range(P):
                        Xo[r, p] = X[r, p]
                        X[r, p] = res[r, p]
                for e in range(E):
                    if c[e] != 0.0:
                        ri = dof0[ei[e]]
                        rj = dof0[ej[e]]
                        ce = c[e] / L[e]
                        for p in range(P):
                            q[p] = ce * (dvp[e, 0] * (Xo[rj, p] - Xo[ri, p]) + dvp[e, 1] * (Xo[rj + 1, p] - Xo[ri + 1, p]))
                        for k in range(2):
                            uk = u[e, k]
                            for p in range(P):
                                X[ri + k, p] += q[p] * uk
                                X[rj + k, p] -= q[p] * uk
                _solve_band_multi(Bm, b, X)
                nd = 0.0
                nx = 0.0
                for r in range(n):
                    for p in range(P):
                        dd = abs(X[r, p] - Xo[r, p])
                        if dd > nd:
                            nd = dd
                        if abs(X[r, p]) > nx:
                            nx = abs(X[r, p])
                if not np.isfinite(nd):
                    return False
                if nd <= 1e-12 * nx or nx == 0.0:
                    ok = True
                    break
            if not ok:
                return False
        if xtol > 0.0:  # Newton on every variant's own step equations, from the linear response
            # plus the previous step's nonlinear correction (smooth in time: saves iterations)
            for r in range(n):
                for p in range(P):
                    Xl[r, p] = X[r, p]
                    X[r, p] += Cn[r, p]
            # each variant iterates until its own test passes, as its run would (the others do not
            # change it: a variant's result does not depend on which variants share the call); the
            # variants still iterating are kept side by side in the ...a arrays (contiguous, the
            # live ones first: vectorised loops), a converged one is written back to X
            Pa = 0
            for p in range(P):
                if col_ok[p]:
                    live[Pa] = p
                    Pa += 1
            for r in range(n):
                for jv in range(Pa):
                    p = live[jv]
                    Xa[r, jv] = X[r, p]
                    gama[r, jv] = gamv[r, p]
            for m in range(M):  # the live variants' velocity numerators U − Z
                for k in range(2):
                    r = dof0[m] + k
                    base = Unew[m, k] - Z[m, k]
                    for jv in range(Pa):
                        Ya[r, jv] = base - dZ[r, live[jv]]
            for e in range(E):  # and their active tension at this step
                te = tens[s + 1, e]
                for jv in range(Pa):
                    p = live[jv]
                    av = act_full[e] + te * darea[e, p]
                    if gen[p] >= 0:
                        av += dact[s + 1, e, gen[p]]
                    acta[e, jv] = av
                    EAa[e, jv] = EAv[e, p]
                    cva[e, jv] = cv[e, p]
            for jv in range(Pa):
                p = live[jv]
                kpa[0, jv] = kpv[0, p]
                kpa[1, jv] = kpv[1, p]
                bta[jv] = beta_p[p]
            for it in range(max_iter):
                if Pa == 0:
                    break
                for r in range(n):
                    for jv in range(Pa):
                        # −R = F − Γ'·V' with V' = (Y + X)/(h·c); F accumulated below
                        Ra[r, jv] = -gama[r, jv] * (Ya[r, jv] + Xa[r, jv]) / hc
                for side in range(2):
                    for k in range(2):
                        r = dof0[N + side] + k
                        um = Unew[N + side, k]
                        for jv in range(Pa):
                            Ra[r, jv] -= kpa[side, jv] * (um + Xa[r, jv])
                for e in range(E):
                    ri = dof0[ei[e]]
                    rj = dof0[ej[e]]
                    cy = d0[e, 0] + Unew[ej[e], 0] - Unew[ei[e], 0]
                    cx = d0[e, 1] + Unew[ej[e], 1] - Unew[ei[e], 1]
                    il0 = 1.0 / L0[e]
                    for jv in range(Pa):
                        dy = cy + Xa[rj, jv] - Xa[ri, jv]
                        dx = cx + Xa[rj + 1, jv] - Xa[ri + 1, jv]
                        Le = np.sqrt(dy * dy + dx * dx)
                        inv = 1.0 / Le
                        eps = Le * il0 - 1.0
                        if linear:
                            f = EAa[e, jv] * eps + acta[e, jv]
                        else:
                            f = EAa[e, jv] * _g(eps, bta[jv])[0] + acta[e, jv]
                        if any_dc:
                            vy = (Ya[rj, jv] + Xa[rj, jv]) - (Ya[ri, jv] + Xa[ri, jv])
                            vx = (Ya[rj + 1, jv] + Xa[rj + 1, jv]) - (Ya[ri + 1, jv] + Xa[ri + 1, jv])
                            f += cva[e, jv] * (dy * vy + dx * vx) * inv / hc
                        fy = f * dy * inv
                        fx = f * dx * inv
                        Ra[ri, jv] += fy
                        Ra[ri + 1, jv] += fx
                        Ra[rj, jv] -= fy
                        Ra[rj + 1, jv] -= fx
                _solve_band_multi(Bm, b, Ra[:, :Pa])
                stats[0] += 1
                stats[1] += Pa
                for jv in range(Pa):
                    ndp[jv] = 0.0
                    nup[jv] = 0.0
                for m in range(M):
                    for k in range(2):
                        r = dof0[m] + k
                        um = Unew[m, k]
                        for jv in range(Pa):
                            Xa[r, jv] += Ra[r, jv]
                            ndp[jv] = max(ndp[jv], abs(Ra[r, jv]))
                            nup[jv] = max(nup[jv], abs(um + Xa[r, jv]))
                Pn = 0  # write the converged ones back; the others move to the front
                for jv in range(Pa):
                    p = live[jv]
                    if ndp[jv] <= xtol * (1.0 + nup[jv]):
                        for r in range(n):
                            X[r, p] = Xa[r, jv]
                        continue
                    if Pn != jv:
                        for r in range(n):
                            Xa[r, Pn] = Xa[r, jv]
                            Ya[r, Pn] = Ya[r, jv]
                            gama[r, Pn] = gama[r, jv]
                        for e in range(E):
                            EAa[e, Pn] = EAa[e, jv]
                            acta[e, Pn] = acta[e, jv]
                            cva[e, Pn] = cva[e, jv]
                        kpa[0, Pn] = kpa[0, jv]
                        kpa[1, Pn] = kpa[1, jv]
                        bta[Pn] = bta[jv]
                    live[Pn] = p
                    Pn += 1
                Pa = Pn
            if Pa > 0:  # drop the variants that did not converge (their values stay finite: 0)
                for jv in range(Pa):
                    col_ok[live[jv]] = False
                for p in range(P):
                    if not col_ok[p]:
                        for r in range(n):
                            X[r, p] = 0.0
                            Xl[r, p] = 0.0
            for r in range(n):
                for p in range(P):
                    Cn[r, p] = X[r, p] - Xl[r, p]
        for r in range(n):
            for p in range(P):
                dUp[r, p] = dUn[r, p]
                dUn[r, p] = X[r, p]
        have_prev = True
        h_prev = h
        if is_out[s + 1]:
            t_out = slot[s + 1]
            for m in range(M):
                for k in range(2):
                    r = dof0[m] + k
                    for p in range(P):
                        dU_out[t_out, m, k, p] = dUn[r, p]
    return True


@_jit
def explicit_run(steps, act, active_idx, d0, ei, ej, L0, EA, beta, c, gamma, kpil, N, dof0, b,
                 is_out, slot, U_out, V_out):
    """Forward Euler over all steps; with dashpots (Γ + C(x))·v = F is solved every step."""
    M = gamma.size
    n = 2 * M
    E = ei.size
    Bm = np.zeros((n, b + 1))
    F = np.zeros((M, 2))
    ftot = np.zeros(E)
    L = np.zeros(E)
    u = np.zeros((E, 2))
    dfdL = np.zeros(E)
    zeros_e = np.zeros(E)
    diag = np.zeros(n)
    act_full = np.zeros(E)
    rvec = np.zeros(n)
    xvec = np.zeros(n)
    U = np.zeros((M, 2))
    V = np.zeros((M, 2))
    any_c = False
    for e in range(E):
        if c[e] != 0.0:
            any_c = True
    for m in range(M):
        diag[dof0[m]] = gamma[m]
        diag[dof0[m] + 1] = gamma[m]
    S = steps.size
    for s in range(S):
        for e in range(E):
            act_full[e] = 0.0
        for q in range(active_idx.size):
            act_full[active_idx[q]] = act[s, q]
        _forces(U, V, False, d0, ei, ej, L0, EA, beta, c, act_full, kpil, N, F, ftot, L, u, dfdL)
        if any_c:
            # f = 0 so the geometric term vanishes: band = Γ + Σ c·u uᵀ
            _assemble_band(Bm, b, dof0, ei, ej, zeros_e, L, u, c, diag)
            if not _chol_band(Bm, b):
                return s
            _scatter(F, dof0, rvec)
            _solve_band(Bm, b, rvec, xvec)
            _gather(xvec, dof0, V)
        else:
            for m in range(M):
                V[m, 0] = F[m, 0] / gamma[m]
                V[m, 1] = F[m, 1] / gamma[m]
        if is_out[s]:
            U_out[slot[s]] = U
            V_out[slot[s]] = V
        if s + 1 < S:
            h = steps[s + 1] - steps[s]
            for m in range(M):
                U[m, 0] += h * V[m, 0]
                U[m, 1] += h * V[m, 1]
    return -1
