"""Robust sub-pixel registration of image patches (Lucas–Kanade by Gauss–Newton), batched.

One solver for every patch tracker of the package: the virtual-particle refinement (affine
model, initialised by the optical flow; :mod:`.tracking`), the static-background drift patches
(affine, warm-started from the neighbouring frame; :mod:`.background`) and the pillar tops
(translation, warm-started; :mod:`.pillars`).

Model
-----
Patch n has its centre c_n (px) and the pixels c_n + o_m of a disc of offsets o_m (weight
W0_nm = 1 where the pixel lies inside the image and the optional mask, else 0). With the warp

    q_nm = c_n + o_m + d_n + B_n o_m      (``model="affine"``: translation d, 2×2 gradient B)
    q_nm = c_n + o_m + d_n                (``model="translation"``)

the residuals r_nm = I(q_nm) − R(c_n + o_m) − b_n (b_n: brightness offset; I the target
image, R the reference) are driven to the robust least-squares condition Σ_m w_nm J_nm r_nm = 0
by Gauss–Newton steps with Huber weights w = W0 · min(1, k/|r|), k = 1.345 × 1.4826 · MAD(r)
re-estimated at every iteration (pixels that do not move with the patch — background across
the tissue edge, a passing particle — are down-weighted). I and R are cubic B-splines of the
images (:func:`spline_coefficients`, mirror boundary). The Jacobian J is built from the
target's central-difference gradient, interpolated bilinearly at the warped pixels (the gradient
at the current warp, so the fixed point is the robust least-squares fit even where the motion
within the patch is not exactly affine). Two alternatives were measured and rejected (figures:
``docs/performance.md``): the spline's exact derivative of the target picks up the interpolated
noise, whose variance depends on the sub-pixel position, and pulls shifts towards half pixels;
a fixed reference-image Jacobian (inverse-compositional style) is not the least-squares fit of
a deforming patch and tracks virtual particles less accurately.
The iteration stops when the translation step is below ``tol_px``. A patch with fewer than
``min_pixels`` usable pixels, a singular system, a non-finite result or a translation that
moves more than ``max_step_px`` from its initial value is reported as not ``ok``.

All patches of a frame are solved in one compiled (numba) kernel.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numba import njit

from .errors import InputError
from .frames import release_pages
from .geometry import disc_offsets

__all__ = ["MODELS", "PatchRegistration", "CropRegistration", "RegistrationResult", "spline_coefficients",
           "gaussian_smooth", "central_gradient", "affine_fit", "spline_coefficients_in_boxes", "spline_sample",
           "gaussian_kernel", "box_work"]

#: registration models accepted by :class:`PatchRegistration`
MODELS = ("affine", "translation")
#: the parameter vector of every patch: translation (dy, dx), gradient (Byy, Byx, Bxy, Bxx), offset b
N_PARAMS = 7


def spline_coefficients(image, smooth_px: float = 0.0, out=None) -> np.ndarray:
    """Cubic B-spline coefficients (float64, mirror boundary) of an image, optionally
    Gaussian-smoothed first (σ = ``smooth_px``).

    The same coefficients as ``scipy.ndimage.spline_filter(image, order=3, mode="mirror")``
    (to ~1e-15 relative; checked by the tests), computed by a compiled recursive filter. scipy's
    exact mirror start sums zᵏ over the whole line, which runs into subnormal numbers for lines
    of ≈ 538–566 px (7× slower there; docs/performance.md); here the start is summed until
    |z|ᵏ < 1e-18 (exactly for shorter lines). ``out``: a C-contiguous float64 array of the
    image's shape to write into (reused buffers spare the page faults of a fresh array)."""
    a = np.asarray(image, np.float64)
    if smooth_px > 0:
        a = gaussian_smooth(a, smooth_px)
    if a.ndim != 2:
        raise InputError(f"spline_coefficients: expected a 2-D image, got shape {a.shape}.")
    if out is None or out.shape != a.shape or out.dtype != np.float64 or not out.flags.c_contiguous:
        out = np.array(a, np.float64, order="C", copy=True)
    else:
        np.copyto(out, a)
    _spline_prefilter_rows(out)
    _spline_prefilter_cols(out)
    return out


def gaussian_smooth(image, sigma_px: float) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter(image, sigma_px)`` of a 2-D image (float64; its kernel
    — radius int(4σ + 0.5) — and its "reflect" boundary) computed by OpenCV's separable filter:
    the same values to ~1e-15 relative (tests), ~5× less CPU on a full frame."""
    a = np.ascontiguousarray(np.asarray(image, np.float64))
    sigma = float(sigma_px)
    r = int(4.0 * sigma + 0.5)
    if not sigma > 0 or r < 1:
        return a.copy()
    if a.ndim != 2 or min(a.shape) <= r:
        from scipy import ndimage as ndi

        return ndi.gaussian_filter(a, sigma)
    import cv2

    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    k /= k.sum()
    return cv2.sepFilter2D(a, cv2.CV_64F, k, k, borderType=cv2.BORDER_REFLECT)


#: pole of the cubic B-spline prefilter, and the terms of the mirror start summed (|z|ᵏ < 1e-18)
_Z = math.sqrt(3.0) - 2.0
_HORIZON = int(math.ceil(math.log(1e-18) / math.log(abs(_Z))))


#: rows filtered together by :func:`_spline_prefilter_rows` (independent recursions interleaved)
_ROW_BLOCK = 8


@njit(cache=True, nogil=True)
def _spline_prefilter_rows(a):
    """Cubic B-spline prefilter (mirror boundary) along axis 1, in place. The recursions of
    :data:`_ROW_BLOCK` rows advance together (each row's arithmetic is unchanged: the same
    values bit for bit; one row's recursion is latency-bound, several overlap)."""
    z = _Z
    H, W = a.shape
    if W == 1:
        return
    lam = (1.0 - z) * (1.0 - 1.0 / z)
    f = z / (z * z - 1.0)
    for i0 in range(0, H, _ROW_BLOCK):
        i1 = min(i0 + _ROW_BLOCK, H)
        for i in range(i0, i1):
            for j in range(W):
                a[i, j] *= lam
            # causal start: Σ zᵏ s[k] over the mirrored line (period 2W−2)
            if W <= _HORIZON:
                zn = z ** (W - 1)
                iz = 1.0 / z
                z2n = zn * zn * iz
                s = a[i, 0] + zn * a[i, W - 1]
                zk = z
                for k in range(1, W - 1):
                    s += (zk + z2n) * a[i, k]
                    z2n *= iz
                    zk *= z
                c0 = s / (1.0 - zn * zn)
            else:
                s = a[i, 0]
                zk = z
                for k in range(1, _HORIZON):
                    s += zk * a[i, k]
                    zk *= z
                c0 = s
            a[i, 0] = c0
        for j in range(1, W):
            for i in range(i0, i1):
                a[i, j] += z * a[i, j - 1]
        for i in range(i0, i1):
            a[i, W - 1] = f * (z * a[i, W - 2] + a[i, W - 1])
        for j in range(W - 2, -1, -1):
            for i in range(i0, i1):
                a[i, j] = z * (a[i, j + 1] - a[i, j])


@njit(cache=True, nogil=True)
def _spline_prefilter_cols(a):
    """Cubic B-spline prefilter (mirror boundary) along axis 0, in place (rows as vectors)."""
    z = _Z
    H, W = a.shape
    if H == 1:
        return
    lam = (1.0 - z) * (1.0 - 1.0 / z)
    for i in range(H):
        for j in range(W):
            a[i, j] *= lam
    c0 = np.empty(W)
    if H <= _HORIZON:
        zn = z ** (H - 1)
        iz = 1.0 / z
        z2n = zn * zn * iz
        for j in range(W):
            c0[j] = a[0, j] + zn * a[H - 1, j]
        zk = z
        for k in range(1, H - 1):
            f = zk + z2n
            for j in range(W):
                c0[j] += f * a[k, j]
            z2n *= iz
            zk *= z
        for j in range(W):
            c0[j] /= 1.0 - zn * zn
    else:
        for j in range(W):
            c0[j] = a[0, j]
        zk = z
        for k in range(1, _HORIZON):
            for j in range(W):
                c0[j] += zk * a[k, j]
            zk *= z
    for j in range(W):
        a[0, j] = c0[j]
    for i in range(1, H):
        for j in range(W):
            a[i, j] += z * a[i - 1, j]
    f = z / (z * z - 1.0)
    for j in range(W):
        a[H - 1, j] = f * (z * a[H - 2, j] + a[H - 1, j])
    for i in range(H - 2, -1, -1):
        for j in range(W):
            a[i, j] = z * (a[i + 1, j] - a[i, j])


def central_gradient(image, out=None) -> tuple[np.ndarray, np.ndarray]:
    """``np.gradient(image)`` of a 2-D image (float64; central differences inside, one-sided at
    the border) in one compiled pass: the same values bit for bit, without numpy's temporaries.
    ``out``: (gy, gx) float64 arrays of the image's shape to write into."""
    a = np.ascontiguousarray(np.asarray(image, np.float64))
    if a.ndim != 2 or min(a.shape) < 2:
        return tuple(np.ascontiguousarray(g) for g in np.gradient(a))
    if out is not None and all(o.shape == a.shape and o.dtype == np.float64 and o.flags.c_contiguous for o in out):
        gy, gx = out
    else:
        gy = np.empty_like(a)
        gx = np.empty_like(a)
    _central_gradient(a, gy, gx)
    return gy, gx


def gaussian_kernel(sigma_px: float) -> np.ndarray:
    """The 1-D kernel of ``scipy.ndimage.gaussian_filter`` (radius int(4σ + 0.5), normalised)."""
    sigma = float(sigma_px)
    r = int(4.0 * sigma + 0.5)
    if not sigma > 0 or r < 1:
        return np.ones(1)
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def spline_coefficients_in_boxes(image, outer, inner, smooth_px: float = 0.0, out=None, work=None) -> np.ndarray:
    """:func:`spline_coefficients` (of the image smoothed by σ = ``smooth_px``) where they are
    needed only: inside the boxes ``inner`` (K, 4) = (y0, y1, x0, x1), each computed on its crop
    ``outer`` (the box grown by a pad, clipped to the image). Where a crop meets the image border
    the boundary rules are the full image's (reflect for the Gaussian, mirror for the spline);
    inside the image, the crop edge's error decays as 0.268ᵏ over the k px of pad (k ≥ 20 after
    the Gaussian's radius: < 1e-11 relative). ``out``: a float64 array of the image's shape
    (reused; left as it was outside the boxes); ``work``: a 1-D float64 scratch array to reuse
    (grown when too small; pass the returned one back, see :func:`box_work`). One compiled call
    for all boxes."""
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"spline_coefficients_in_boxes: expected a 2-D image, got shape {a.shape}.")
    if out is None:
        out = np.zeros(a.shape, np.float64)
    k = gaussian_kernel(smooth_px)
    outer = np.ascontiguousarray(outer, np.int64)
    work = box_work(outer, work)
    _box_coefficients(np.ascontiguousarray(a, np.float64), outer, np.ascontiguousarray(inner, np.int64), k, out,
                      work)
    return out


def box_work(outer, work=None) -> np.ndarray:
    """Scratch for :func:`spline_coefficients_in_boxes` on the crops ``outer`` (K, 4): ``work``
    when it is large enough, else a new one (keep it: a reused buffer spares the page faults of
    fresh memory every frame)."""
    o = np.asarray(outer, np.int64).reshape(-1, 4)
    need = 2 * int(max([(y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in o if y1 > y0 and x1 > x0], default=1))
    if work is None or work.size < need or work.dtype != np.float64:
        work = np.empty(need, np.float64)
    return work


def spline_sample(coef, points_yx, out=None) -> np.ndarray:
    """Values of the cubic B-spline with coefficients ``coef`` at the points (n, 2) (y, x) px:
    ``scipy.ndimage.map_coordinates(coef, points.T, order=3, prefilter=False)`` for points inside
    the image, in one compiled loop."""
    pts = np.ascontiguousarray(points_yx, np.float64)
    if out is None:
        out = np.empty(pts.shape[0])
    _sample_points(coef, pts, out)
    return out


# -- compiled kernels -------------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _central_gradient(a, gy, gx):
    """np.gradient of a 2-D array with at least 2 rows and 2 columns (same arithmetic)."""
    H, W = a.shape
    for j in range(W):
        gy[0, j] = (a[1, j] - a[0, j]) / 1.0
        gy[H - 1, j] = (a[H - 1, j] - a[H - 2, j]) / 1.0
    for i in range(1, H - 1):
        for j in range(W):
            gy[i, j] = (a[i + 1, j] - a[i - 1, j]) / 2.0
    for i in range(H):
        gx[i, 0] = (a[i, 1] - a[i, 0]) / 1.0
        for j in range(1, W - 1):
            gx[i, j] = (a[i, j + 1] - a[i, j - 1]) / 2.0
        gx[i, W - 1] = (a[i, W - 1] - a[i, W - 2]) / 1.0


@njit(cache=True, nogil=True, inline="always")
def _mirror(i, n):
    if n == 1:
        return 0
    period = 2 * (n - 1)
    i = abs(i) % period
    return i if i < n else period - i


@njit(cache=True, nogil=True, inline="always")
def _spline_value(coef, y, x):
    """Value of the cubic B-spline with coefficients ``coef`` at (y, x) (clamped to the image)."""
    H, W = coef.shape
    if y < 0.0:
        y = 0.0
    elif y > H - 1.0:
        y = H - 1.0
    if x < 0.0:
        x = 0.0
    elif x > W - 1.0:
        x = W - 1.0
    fy = math.floor(y)
    fx = math.floor(x)
    ty = y - fy
    tx = x - fx
    iy = int(fy)
    ix = int(fx)
    sy = 1.0 - ty
    sx = 1.0 - tx
    wy0 = sy * sy * sy / 6.0
    wy1 = (3.0 * ty * ty * ty - 6.0 * ty * ty + 4.0) / 6.0
    wy2 = (-3.0 * ty * ty * ty + 3.0 * ty * ty + 3.0 * ty + 1.0) / 6.0
    wy3 = ty * ty * ty / 6.0
    wx0 = sx * sx * sx / 6.0
    wx1 = (3.0 * tx * tx * tx - 6.0 * tx * tx + 4.0) / 6.0
    wx2 = (-3.0 * tx * tx * tx + 3.0 * tx * tx + 3.0 * tx + 1.0) / 6.0
    wx3 = tx * tx * tx / 6.0
    if iy >= 1 and iy + 2 <= H - 1:
        r0, r1, r2, r3 = iy - 1, iy, iy + 1, iy + 2
    else:
        r0, r1, r2, r3 = _mirror(iy - 1, H), _mirror(iy, H), _mirror(iy + 1, H), _mirror(iy + 2, H)
    if ix >= 1 and ix + 2 <= W - 1:
        c0, c1, c2, c3 = ix - 1, ix, ix + 1, ix + 2
    else:
        c0, c1, c2, c3 = _mirror(ix - 1, W), _mirror(ix, W), _mirror(ix + 1, W), _mirror(ix + 2, W)
    return (wy0 * (wx0 * coef[r0, c0] + wx1 * coef[r0, c1] + wx2 * coef[r0, c2] + wx3 * coef[r0, c3])
            + wy1 * (wx0 * coef[r1, c0] + wx1 * coef[r1, c1] + wx2 * coef[r1, c2] + wx3 * coef[r1, c3])
            + wy2 * (wx0 * coef[r2, c0] + wx1 * coef[r2, c1] + wx2 * coef[r2, c2] + wx3 * coef[r2, c3])
            + wy3 * (wx0 * coef[r3, c0] + wx1 * coef[r3, c1] + wx2 * coef[r3, c2] + wx3 * coef[r3, c3]))


@njit(cache=True, nogil=True)
def _reflect(i, n):
    """Index i folded into 0..n−1 by half-sample symmetry (scipy "reflect", OpenCV BORDER_REFLECT)."""
    while i < 0 or i >= n:
        if i < 0:
            i = -i - 1
        else:
            i = 2 * n - i - 1
    return i


@njit(cache=True, nogil=True)
def _box_coefficients(img, outer, inner, k, out, work):
    """Gaussian (kernel k, reflect) then cubic-spline prefilter (mirror) of every crop ``outer``;
    the part inside ``inner`` written into ``out`` (see :func:`spline_coefficients_in_boxes`).
    ``work``: float64 scratch of at least twice the largest crop's pixels."""
    r = (k.size - 1) // 2
    for b in range(outer.shape[0]):
        y0, y1, x0, x1 = outer[b, 0], outer[b, 1], outer[b, 2], outer[b, 3]
        H = y1 - y0
        W = x1 - x0
        if H <= 0 or W <= 0:
            continue
        tmp = work[:H * W].reshape((H, W))
        if r == 0:
            for i in range(H):
                for j in range(W):
                    tmp[i, j] = img[y0 + i, x0 + j]
        else:
            rows = work[H * W:2 * H * W].reshape((H, W))
            for i in range(H):
                src = img[y0 + i]
                dst = rows[i]
                for j in range(W):
                    if r <= j < W - r:
                        dst[j] = 0.0
                    else:
                        s = 0.0
                        for t in range(-r, r + 1):
                            s += k[t + r] * src[x0 + _reflect(j + t, W)]
                        dst[j] = s
                # the interior: tap by tap over the row (the same sum per pixel; indices from
                # range() only, so the compiler vectorises: no negative-index wrap-around checks)
                inner_dst = dst[r:]
                for t in range(2 * r + 1):
                    kt = k[t]
                    tap = src[x0 + t:]
                    for j in range(W - 2 * r):
                        inner_dst[j] += kt * tap[j]
            for i in range(H):
                for j in range(W):
                    tmp[i, j] = 0.0
                for t in range(-r, r + 1):
                    ii = _reflect(i + t, H)
                    kt = k[t + r]
                    for j in range(W):
                        tmp[i, j] += kt * rows[ii, j]
        _spline_prefilter_rows(tmp)
        _spline_prefilter_cols(tmp)
        for i in range(inner[b, 0], inner[b, 1]):
            for j in range(inner[b, 2], inner[b, 3]):
                out[i, j] = tmp[i - y0, j - x0]


@njit(cache=True, nogil=True)
def _sample_points(coef, pts, out):
    for n in range(pts.shape[0]):
        out[n] = _spline_value(coef, pts[n, 0], pts[n, 1])


@njit(cache=True, nogil=True)
def _sample_reference(coef, centres, offs, weight, out_vals):
    """Reference values R(c_n + o_m) (0 where the weight is 0)."""
    N = centres.shape[0]
    M = offs.shape[0]
    for n in range(N):
        for m in range(M):
            out_vals[n, m] = (_spline_value(coef, centres[n, 0] + offs[m, 0], centres[n, 1] + offs[m, 1])
                              if weight[n, m] > 0.0 else 0.0)


@njit(cache=True, nogil=True)
def _cholesky_solve(H, g, p):
    """Solve H x = g (p × p, symmetric positive definite) in place of g; False if singular."""
    L = np.zeros((p, p))
    for i in range(p):
        for j in range(i + 1):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(p):
        s = g[i]
        for k in range(i):
            s -= L[i, k] * g[k]
        g[i] = s / L[i, i]
    for i in range(p - 1, -1, -1):
        s = g[i]
        for k in range(i + 1, p):
            s -= L[k, i] * g[k]
        g[i] = s / L[i, i]
    return True


@njit(cache=True, nogil=True, inline="always")
def _jacobian(J, gy, gx, oy, ox, affine):
    J[0] = gy
    J[1] = gx
    if affine:
        J[2] = gy * oy
        J[3] = gy * ox
        J[4] = gx * oy
        J[5] = gx * ox
        J[6] = -1.0
    else:
        J[2] = -1.0


@njit(cache=True, nogil=True, inline="always")
def _accumulate(H, g, J, w, rk, npar):
    """H += w J Jᵀ (lower triangle), g += w J r for one pixel."""
    for i in range(npar):
        wi = w * J[i]
        g[i] += wi * rk
        for j in range(i + 1):
            H[i, j] += wi * J[j]


@njit(cache=True, nogil=True)
def _register(coef, grad_y, grad_x, centres, offs, pix, npix, ref_vals, usable, params, affine, max_iter,
              tol, max_step, rho_out, iters_out, ok_out):
    """Gauss–Newton on every usable patch, in place on ``params`` (N, 7); ``coef``: the target's
    spline coefficients, ``grad_y``/``grad_x``: its central-difference gradient."""
    N = centres.shape[0]
    M = offs.shape[0]
    npar = 7 if affine else 3
    idx = np.array([0, 1, 2, 3, 4, 5, 6]) if affine else np.array([0, 1, 6, 0, 0, 0, 0])
    r = np.empty(M)
    tmp = np.empty(M)
    tgy = np.empty(M)
    tgx = np.empty(M)
    J = np.empty(7)
    H = np.empty((7, 7))
    g = np.empty(7)
    for n in range(N):
        ok_out[n] = False
        iters_out[n] = 0
        rho_out[n] = np.nan
        if not usable[n]:
            continue
        cnt = npix[n]
        cy = centres[n, 0]
        cx = centres[n, 1]
        d0y = params[n, 0]
        d0x = params[n, 1]
        good = True
        it = 0
        while it < max_iter:
            it += 1
            p0, p1, p2, p3, p4, p5, p6 = (params[n, 0], params[n, 1], params[n, 2], params[n, 3], params[n, 4],
                                          params[n, 5], params[n, 6])
            # residuals and target gradients at the warped pixels
            for k in range(cnt):
                m = pix[n, k]
                oy = offs[m, 0]
                ox = offs[m, 1]
                yq = cy + oy + p0 + p2 * oy + p3 * ox
                xq = cx + ox + p1 + p4 * oy + p5 * ox
                rk = _spline_value(coef, yq, xq) - ref_vals[n, m] - p6
                r[k] = rk
                tmp[k] = rk
                # both gradients at one bilinear placement (grad_x has grad_y's shape)
                iy, ix, iy1, ix1, ty, tx = _bilinear(grad_y, yq, xq)
                sy = 1.0 - ty
                sx = 1.0 - tx
                tgy[k] = (sy * (sx * grad_y[iy, ix] + tx * grad_y[iy, ix1])
                          + ty * (sx * grad_y[iy1, ix] + tx * grad_y[iy1, ix1]))
                tgx[k] = (sy * (sx * grad_x[iy, ix] + tx * grad_x[iy, ix1])
                          + ty * (sx * grad_x[iy1, ix] + tx * grad_x[iy1, ix1]))
            med = np.median(tmp[:cnt])
            for k in range(cnt):
                tmp[k] = abs(r[k] - med)
            kh = 1.345 * max(1.4826 * np.median(tmp[:cnt]), 1e-12)
            # normal equations H = Σ w J Jᵀ, g = Σ w J r (Huber weights w)
            for i in range(npar):
                g[i] = 0.0
                for j in range(i + 1):
                    H[i, j] = 0.0
            for k in range(cnt):
                m = pix[n, k]
                rk = r[k]
                a = abs(rk)
                w = 1.0 if a <= kh else kh / a
                _jacobian(J, tgy[k], tgx[k], offs[m, 0], offs[m, 1], affine)
                if affine:  # constant loop bounds: unrolled by the compiler
                    _accumulate(H, g, J, w, rk, 7)
                else:
                    _accumulate(H, g, J, w, rk, 3)
            tr = 0.0
            for i in range(npar):
                tr += H[i, i]
                for j in range(i):
                    H[j, i] = H[i, j]
            for i in range(npar):
                H[i, i] += 1e-9 * tr + 1e-12
            if not _cholesky_solve(H, g, npar):
                good = False
                break
            for i in range(npar):
                params[n, idx[i]] -= g[i]
            # keep the translation within max_step of its initial value
            ey = params[n, 0] - d0y
            ex = params[n, 1] - d0x
            e = math.sqrt(ey * ey + ex * ex)
            if e > max_step:
                params[n, 0] = d0y + ey * max_step / e
                params[n, 1] = d0x + ex * max_step / e
            if math.sqrt(g[0] * g[0] + g[1] * g[1]) < tol:
                break
        iters_out[n] = it
        # normalised residual of the last evaluation: std(r) over the patch
        s = 0.0
        s2 = 0.0
        for k in range(cnt):
            s += r[k]
            s2 += r[k] * r[k]
        mean = s / cnt
        rho_out[n] = math.sqrt(max(s2 / cnt - mean * mean, 0.0))
        fin = True
        for i in range(7):
            if not np.isfinite(params[n, i]):
                fin = False
        ey = params[n, 0] - d0y
        ex = params[n, 1] - d0x
        ok_out[n] = good and fin and math.sqrt(ey * ey + ex * ex) < max_step


@njit(cache=True, nogil=True)
def _bilinear(img, y, x):
    H, W = img.shape[0], img.shape[1]
    if y < 0.0:
        y = 0.0
    elif y > H - 1.0:
        y = H - 1.0
    if x < 0.0:
        x = 0.0
    elif x > W - 1.0:
        x = W - 1.0
    iy = min(int(y), H - 2) if H > 1 else 0
    ix = min(int(x), W - 2) if W > 1 else 0
    ty = y - iy
    tx = x - ix
    iy1 = min(iy + 1, H - 1)
    ix1 = min(ix + 1, W - 1)
    return iy, ix, iy1, ix1, ty, tx


@njit(cache=True, nogil=True)
def _affine_fit_flow(flow, centres, offs, weight, out):
    """Weighted least-squares affine fit u(o) ≈ d + B o of the flow (bilinear) on each patch."""
    N = centres.shape[0]
    M = offs.shape[0]
    A = np.empty((3, 3))
    b = np.empty((3, 2))
    col = np.empty(3)
    for n in range(N):
        for i in range(3):
            for k in range(2):
                b[i, k] = 0.0
            for j in range(3):
                A[i, j] = 0.0
        for m in range(M):
            w = weight[n, m] + 1e-9
            oy = offs[m, 0]
            ox = offs[m, 1]
            iy, ix, iy1, ix1, ty, tx = _bilinear(flow, centres[n, 0] + oy, centres[n, 1] + ox)
            uy = ((1 - ty) * ((1 - tx) * flow[iy, ix, 0] + tx * flow[iy, ix1, 0])
                  + ty * ((1 - tx) * flow[iy1, ix, 0] + tx * flow[iy1, ix1, 0]))
            ux = ((1 - ty) * ((1 - tx) * flow[iy, ix, 1] + tx * flow[iy, ix1, 1])
                  + ty * ((1 - tx) * flow[iy1, ix, 1] + tx * flow[iy1, ix1, 1]))
            col[0] = 1.0
            col[1] = oy
            col[2] = ox
            for i in range(3):
                b[i, 0] += w * col[i] * uy
                b[i, 1] += w * col[i] * ux
                for j in range(3):
                    A[i, j] += w * col[i] * col[j]
        for k in range(2):
            g = np.empty(3)
            for i in range(3):
                g[i] = b[i, k]
            if _cholesky_solve(A, g, 3):
                out[n, k] = g[0]
                out[n, 2 + 2 * k] = g[1]
                out[n, 3 + 2 * k] = g[2]
            else:
                out[n, k] = np.nan


# -- public interface -------------------------------------------------------------------------------

@dataclasses.dataclass
class RegistrationResult:
    """What :class:`PatchRegistration` found in one frame.

    shift_px : (N, 2) translation (dy, dx) px of each patch centre (the initial value where not ``ok``).
    params : (N, 7) [dy, dx, Byy, Byx, Bxy, Bxx, b] (B: displacement gradient, b: brightness offset).
    ok : (N,) bool, see the module docstring.
    rho : (N,) normalised photometric residual std(r)/std(R) of the patch (NaN where not usable).
    iterations : (N,) Gauss–Newton iterations.
    """

    shift_px: np.ndarray
    params: np.ndarray
    ok: np.ndarray
    rho: np.ndarray
    iterations: np.ndarray


class PatchRegistration:
    """Registration of N disc patches of a reference image (see the module docstring).

    Parameters
    ----------
    reference : (h, w) reference image (or a crop of it whose top-left pixel is ``origin``).
    centres_yx : (N, 2) patch centres (px, full-frame coordinates).
    radius_px : disc radius (px).
    model : ``"affine"`` or ``"translation"``.
    mask : optional bool image (same shape and origin as ``reference``): only its pixels count.
    origin : (y0, x0) px of ``reference``'s top-left pixel in the frame.
    smooth_px : Gaussian σ (px) applied to the reference and every target image first.
    min_pixels : patches with fewer usable pixels are not solved.
    max_iter, tol_px : Gauss–Newton iterations and stopping threshold (translation step, px).
    max_step_px : largest change of the translation from its initial value (px; default a
        third of the radius); beyond it the patch is not ``ok``.
    """

    def __init__(self, reference, centres_yx, radius_px: float, *, model: str = "affine", mask=None,
                 origin=(0, 0), smooth_px: float = 0.0, min_pixels: int = 12, max_iter: int = 10,
                 tol_px: float = 1e-3, max_step_px: float | None = None):
        if model not in MODELS:
            raise InputError(f"Registration model must be one of {MODELS}, got {model!r}.")
        if not radius_px > 0:
            raise InputError(f"Patch radius must be > 0 px (got {radius_px}).")
        ref = np.asarray(reference, np.float64)
        if ref.ndim != 2:
            raise InputError(f"Registration: the reference must be a 2-D image, got shape {ref.shape}.")
        self.model = model
        self.radius_px = float(radius_px)
        self.smooth_px = float(smooth_px)
        self.max_iter = int(max_iter)
        self.tol_px = float(tol_px)
        self.max_step_px = self.radius_px / 3.0 if max_step_px is None else float(max_step_px)
        self.origin = np.asarray(origin, float).reshape(2)
        self.centres = np.asarray(centres_yx, float).reshape(-1, 2)
        self.offsets = disc_offsets(self.radius_px)
        local = self.centres - self.origin
        P = local[:, None, :] + self.offsets[None]
        h, w = ref.shape
        inside = (P[..., 0] >= 0) & (P[..., 0] <= h - 1) & (P[..., 1] >= 0) & (P[..., 1] <= w - 1)
        if mask is not None:
            mk = np.asarray(mask, bool)
            if mk.shape != ref.shape:
                raise InputError(f"Registration mask has shape {mk.shape}, expected the reference's {ref.shape}.")
            iy = np.clip(np.rint(P[..., 0]).astype(int), 0, h - 1)
            ix = np.clip(np.rint(P[..., 1]).astype(int), 0, w - 1)
            inside &= mk[iy, ix]
        self.weight = np.ascontiguousarray(inside.astype(np.float64))
        self.n_pixels = inside.sum(axis=1)
        # each patch's usable pixels, first n_pixels[n] entries of row n
        order = np.argsort(~inside, axis=1, kind="stable")
        self._pix = np.ascontiguousarray(order.astype(np.int64))
        self._npix = self.n_pixels.astype(np.int64)
        self.usable = self.n_pixels >= int(min_pixels)
        coef = spline_coefficients(ref, self.smooth_px)
        self.ref_vals = np.zeros(self.weight.shape)
        _sample_reference(coef, np.ascontiguousarray(local), self.offsets, self.weight, self.ref_vals)
        W0 = self.weight
        cnt = np.maximum(W0.sum(1), 1)
        mean = (W0 * self.ref_vals).sum(1) / cnt
        std = np.sqrt(np.maximum((W0 * (self.ref_vals - mean[:, None]) ** 2).sum(1) / cnt, 0))
        self.ref_std = np.maximum(std, 1e-6 * max(float(np.ptp(ref)), 1e-12))
        self._buffers = None  # work arrays of __call__ (one thread per instance)

    def __len__(self) -> int:
        return self.centres.shape[0]

    def initial_from_flow(self, flow, flow_origin=(0, 0)) -> np.ndarray:
        """(N, 7) initial parameters: the weighted least-squares affine fit of a flow field
        (H, W, 2) (dy, dx px, top-left pixel at ``flow_origin``) on every patch (bilinear)."""
        f = np.ascontiguousarray(np.asarray(flow, np.float32))
        if f.ndim != 3 or f.shape[2] != 2:
            raise InputError(f"Registration: flow must have shape (H, W, 2), got {f.shape}.")
        out = np.zeros((len(self), N_PARAMS))
        local = np.ascontiguousarray(self.centres - np.asarray(flow_origin, float))
        _affine_fit_flow(f, local, self.offsets, self.weight, out)
        if self.model == "translation":
            out[:, 2:6] = 0.0
        return out

    def __call__(self, image, init=None, *, origin=(0, 0)) -> RegistrationResult:
        """Register every patch in ``image`` (a frame, or a crop with top-left pixel ``origin``).

        ``init``: (N, 2) initial translations, (N, 7) initial parameters, or None (zero).
        """
        N = len(self)
        p = np.zeros((N, N_PARAMS))
        if init is not None:
            a = np.asarray(init, float)
            if a.shape == (N, 2):
                p[:, :2] = a
            elif a.shape == (N, N_PARAMS):
                p[:] = a
            else:
                raise InputError(f"Registration: init must have shape ({N}, 2) or ({N}, {N_PARAMS}), got {a.shape}.")
        if self.model == "translation":
            p[:, 2:6] = 0.0
        p0 = p[:, :2].copy()
        bad_init = ~np.isfinite(p).all(axis=1)
        p[bad_init] = 0.0
        img = np.asarray(image, np.float64)
        if self.smooth_px > 0:
            img = gaussian_smooth(img, self.smooth_px)
        buf = self._buffers if self._buffers is not None and self._buffers[0].shape == img.shape else None
        if buf is None:  # kept for the next frame (same crop): no fresh pages to fault in
            buf = self._buffers = tuple(np.empty(img.shape) for _ in range(3))
        coef = spline_coefficients(img, out=buf[0])
        gy, gx = central_gradient(img, out=buf[1:])
        local = np.ascontiguousarray(self.centres - np.asarray(origin, float))
        rho = np.empty(N)
        its = np.zeros(N, np.int64)
        ok = np.zeros(N, np.bool_)
        _register(coef, gy, gx, local, self.offsets, self._pix, self._npix, self.ref_vals, self.usable & ~bad_init, p,
                  self.model == "affine", self.max_iter, self.tol_px, self.max_step_px, rho, its, ok)
        shift = np.where(ok[:, None], p[:, :2], p0)
        return RegistrationResult(shift_px=shift, params=p, ok=ok, rho=rho / self.ref_std, iterations=its)


class CropRegistration:
    """:class:`PatchRegistration` of patches scattered over a frame, each on its own crop.

    The crops (the patch disc plus ``pad_px`` around the rounded centre; beyond the frame border
    mirrored, as the spline's boundary is) are stacked into one mosaic image, so every frame
    costs one spline filter and one kernel call however many patches there are, and only the
    patches' neighbourhoods are read. ``pad_px`` must cover the largest expected motion (the
    accepted step) plus the spline's support (~4 px). Takes and returns full-frame coordinates;
    other keywords as :class:`PatchRegistration`.
    """

    def __init__(self, frame, centres_yx, radius_px: float, *, pad_px: float, mask=None, **kw):
        self.shape = tuple(int(v) for v in np.shape(frame)[:2])
        Y, X = self.shape
        self.centres = np.asarray(centres_yx, float).reshape(-1, 2)
        self.half = int(np.ceil(radius_px)) + int(np.ceil(pad_px))
        size = 2 * self.half + 1
        self.corners = np.round(self.centres).astype(int) - self.half  # top-left of each crop (frame px)
        mk = np.ones(self.shape, bool) if mask is None else np.asarray(mask, bool)
        if mk.shape != self.shape:
            raise InputError(f"Registration mask has shape {mk.shape}, expected the frame shape {self.shape}.")
        inside = np.zeros((len(self.centres) * size, size), bool)
        local = np.empty_like(self.centres)
        for k, (y0, x0) in enumerate(self.corners):
            sy, sx = slice(max(y0, 0), min(y0 + size, Y)), slice(max(x0, 0), min(x0 + size, X))
            inside[k * size + sy.start - y0:k * size + sy.stop - y0, sx.start - x0:sx.stop - x0] = mk[sy, sx]
            local[k] = self.centres[k] - (y0, x0) + (k * size, 0)
        self._size = size
        self.reg = PatchRegistration(self._mosaic(frame), local, radius_px, mask=inside, **kw)

    def _mosaic(self, frame) -> np.ndarray:
        Y, X = self.shape
        size = self._size
        out = np.empty((len(self.centres) * size, size))
        for k, (y0, x0) in enumerate(self.corners):
            a, b, c, d = max(y0, 0), min(y0 + size, Y), max(x0, 0), min(x0 + size, X)
            crop = np.asarray(frame[a:b, c:d], np.float64)
            pads = ((a - y0, y0 + size - b), (c - x0, x0 + size - d))
            if any(v for pr in pads for v in pr):
                crop = np.pad(crop, pads, mode="reflect" if min(crop.shape) > 1 else "edge")
            out[k * size:(k + 1) * size] = crop
        release_pages(frame)  # a frame of a read-only memory map: not kept resident (core.frames)
        return out

    def __len__(self) -> int:
        return len(self.reg)

    @property
    def usable(self) -> np.ndarray:
        return self.reg.usable

    @property
    def max_step_px(self) -> float:
        return self.reg.max_step_px

    def __call__(self, frame, init=None) -> RegistrationResult:
        """Register every patch in ``frame`` (a full frame: anything that slices like a 2-D array)."""
        return self.reg(self._mosaic(frame), init)


def affine_fit(flow, centres_yx, radius_px: float, weight=None) -> np.ndarray:
    """(N, 6) [dy, dx, Byy, Byx, Bxy, Bxx]: least-squares affine fit of a flow field on discs of
    ``radius_px`` around ``centres_yx`` (px, flow coordinates; optional (N, M) pixel weights)."""
    offs = disc_offsets(radius_px)
    c = np.ascontiguousarray(np.asarray(centres_yx, float).reshape(-1, 2))
    w = np.ones((c.shape[0], offs.shape[0])) if weight is None else np.asarray(weight, float)
    out = np.zeros((c.shape[0], N_PARAMS))
    _affine_fit_flow(np.ascontiguousarray(np.asarray(flow, np.float32)), c, offs, np.ascontiguousarray(w), out)
    return out[:, :6]
