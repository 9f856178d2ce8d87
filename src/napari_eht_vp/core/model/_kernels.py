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
                 dof0, b, is_out, slot, U_out, V_out, state_U, state_Up, state_h, stats, xtol, max_iter):
    """Integrate all steps; returns the index of the first step that failed, or −1.

    ``state_U``/``state_Up`` (M, 2) and ``state_h`` (1,) hold the current/previous state and the
    previous step on return (the starting point for a fallback). ``stats``: [iterations, factorisations].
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
        if is_out[s + 1]:
            U_out[slot[s + 1]] = U
            V_out[slot[s + 1]] = V
    state_U[:] = U
    state_Up[:] = Up
    state_h[0] = h_prev
    return -1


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
