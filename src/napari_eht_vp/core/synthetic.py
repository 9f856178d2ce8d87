"""Synthetic brightfield EHT recordings with exact ground truth.

A synthetic recording shows a textured tissue strip suspended between two pillar tops on a
lighter background, like a real brightfield movie of an engineered heart tissue (EHT):

* **tissue** — a "bone"-shaped strip (narrow in the middle, flaring towards the pillars and
  wrapping around them) with cell-scale speckle elongated along the tissue axis, slower
  mottling, darkening towards the thick centre line and a dark rim at its soft edge;
* **pillar tops** — bright discs with a dark edge ring, moving *rigidly*;
* **background** — light, with a faint static texture.

Every layer is a *continuous*, band-limited function of its own reference (rest) coordinates:
random textures are generated once on a 2× oversampled grid by filtering white noise in the
Fourier domain (band-limited to ``max_frequency_cyc_per_px``, well below the 0.5 cycles/px
Nyquist limit of the sampled images) and evaluated anywhere by cubic B-spline interpolation;
shapes (tissue outline, dark rim, pillar discs) are analytic smooth functions. Frame ``t`` is
rendered by mapping each pixel ``x`` back to reference coordinates:

* background: ``x − g(t)`` (``g`` = global shift, e.g. stage drift);
* pillar ``k``: ``x − g(t) − d_k(t)`` (rigid pillar-top displacement);
* tissue: the solution ``X`` of ``X + u(X, t) = x − g(t)``, found by the vectorised
  fixed-point iteration ``X ← x − g − u(X, t)`` until every pixel moved less than
  :data:`INVERSE_TOL_PX` (1e-6 px);

then compositing ``background → tissue (alpha) → pillar tops (alpha)``. Optionally a
Gaussian PSF (per frame), multiplicative illumination flicker and Gaussian noise are added.
Because the texture is a continuous function evaluated at the exact inverse-mapped
position, the rendered images agree with the ground truth to the interpolation accuracy
of the spline (≪ 0.01 px).

Motion comes from a pluggable :class:`DisplacementSource` (see ``docs/architecture.md``):
:class:`AnalyticContraction` (axial shortening towards the centre plus transverse
narrowing, times a Hill twitch) and :class:`RigidShift` here, and the model-driven
``NetworkSource`` in :mod:`napari_eht_vp.core.model.source`. :func:`generate` is generic
over the protocol.

Conventions: image coordinates (y, x) in px; displacements (dy, dx) in px; times in s;
the reference frame is the rest configuration (frame 0 is at rest by default because the
twitch onset is after t = 0); pillar deflection is inward positive (left pillar: +axis,
right pillar: −axis) and excludes the global shift (the stage moves the pillar bases too).
"""

from __future__ import annotations

import dataclasses
import io
import json
import time
import warnings
from pathlib import Path
from typing import Callable, Protocol, runtime_checkable

import numba
import numpy as np
from scipy import ndimage

from .errors import InputError
from .params import Params
from .rundir import ForceTrace, write_json
from .tracks import atomic_write_text
from .twitch import HillTwitch

__all__ = [
    "SyntheticParams",
    "DisplacementSource",
    "AnalyticContraction",
    "RigidShift",
    "GroundTruth",
    "SyntheticRecording",
    "generate",
    "sample_recording",
    "params_from_json",
    "AliasingWarning",
    "INVERSE_TOL_PX",
]

#: convergence tolerance (px) of the inverse map X + u(X, t) = x
INVERSE_TOL_PX = 1e-6
#: maximum number of fixed-point iterations of the inverse map
INVERSE_MAX_ITER = 200

_DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float32": np.float32}


class AliasingWarning(UserWarning):
    """Synthetic-scene settings that put power near the Nyquist frequency (aliasing)."""


def _smoothstep(d, width):
    """Soft step 0 → 1 across d = 0 with transition width ``width`` (px): ½(1 + tanh(d/w))."""
    return 0.5 * (1.0 + np.tanh(np.asarray(d) / max(float(width), 1e-9)))


def _soft_range(v, lo=0.02, hi=0.98, softness=0.02):
    """numpy reference of :func:`_soft_range_kernel`: smoothly confine intensities to about [lo, hi] (softplus floor and ceiling).

    Keeps rendered frames free of hard clipping (which would make them non-smooth
    functions of position); values well inside the range are unchanged (< 1e-9 change
    for v farther than 0.4 from either bound with the default softness 0.02).
    """
    v = lo + softness * np.logaddexp(0.0, (np.asarray(v) - lo) / softness)
    return hi - softness * np.logaddexp(0.0, (hi - v) / softness)


def _smootherstep01(x):
    """numpy reference of the anchor blend in :func:`_analytic_displacement`: C² step: 0 for x ≤ 0, 1 for x ≥ 1, 6x⁵ − 15x⁴ + 10x³ between."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


@numba.njit(cache=True)
def _tissue_kernel(y, x, c):  # pragma: no cover - compiled
    """Tissue layer in reference coordinates: signed distance to the outline (px), alpha
    (soft edge) and the shading without the random texture.

    Outline: smooth union of the bone-shaped strip (half width w(s) = w_c + Δw·q^2.5,
    q = |s|/L, ended near the pillar centres by a smooth minimum with corners rounded on
    the flare scale) and a disc of radius R = pillar radius + wrap around each pillar.
    Shading: tissue level − centre darkening · (1 − (n/w)²) away from the pillars − wrap
    darkening near the pillars − a Gaussian dark rim just inside the outline.
    """
    cy0, cx0, ay, ax, qy, qx, L, R = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    wc, dw, kend = c[8], c[9], c[10]
    ly, lx, ry, rx = c[11], c[12], c[13], c[14]
    edge, rim_depth, rim_w, level, cdark, wdark, wrap_px = c[15], c[16], c[17], c[18], c[19], c[20], c[21]
    n = y.size
    d_out = np.empty(n)
    a_out = np.empty(n)
    v_out = np.empty(n)
    kdisc = 0.5 * kend
    wrap_reach = R + 0.3 * wrap_px + 8.0 * 0.4 * wrap_px  # beyond: wrap darkening < 1e-6
    for i in range(n):
        yy = y[i] - cy0
        xx = x[i] - cx0
        s = yy * ay + xx * ax
        t = yy * qy + xx * qx
        q = min(abs(s) / L, 1.0)
        hw = wc + dw * q * q * np.sqrt(q)
        a = hw - abs(t)
        b = L + 0.25 * R - abs(s)
        d = 0.5 * (a + b - np.sqrt((a - b) ** 2 + kend * kend))  # smooth min
        rl = np.sqrt((y[i] - ly) ** 2 + (x[i] - lx) ** 2)
        rr = np.sqrt((y[i] - ry) ** 2 + (x[i] - rx) ** 2)
        e = R - rl
        d = 0.5 * (d + e + np.sqrt((d - e) ** 2 + kdisc * kdisc))  # smooth max
        e = R - rr
        d = 0.5 * (d + e + np.sqrt((d - e) ** 2 + kdisc * kdisc))
        d_out[i] = d
        if d <= -14.0 * edge:
            a_out[i] = 0.0
            v_out[i] = 0.0
            continue
        a_out[i] = 1.0 if d >= 14.0 * edge else 0.5 * (1.0 + np.tanh(d / edge))
        thick = 1.0 - (t / max(hw, 1.0)) ** 2
        thick = min(max(thick, 0.0), 1.0)
        wrap = 0.0
        rmin = min(rl, rr)
        if rmin < wrap_reach:
            wrap = 1.0 - 0.5 * (1.0 + np.tanh((rmin - R - 0.3 * wrap_px) / (0.4 * wrap_px)))
        z = (d - 1.2 * rim_w) / rim_w
        rim = rim_depth * np.exp(-0.5 * z * z) if abs(z) < 9.0 else 0.0
        v_out[i] = level - cdark * thick * (1.0 - wrap) - wdark * wrap - rim * (1.0 - 0.5 * wrap)
    return d_out, a_out, v_out


@numba.njit(cache=True)
def _soft_range_kernel(v, lo, hi, softness):  # pragma: no cover - compiled
    out = np.empty_like(v)
    for i in range(v.size):
        if lo + 20.0 * softness < v[i] < hi - 20.0 * softness:  # change < 1e-9 · softness
            out[i] = v[i]
            continue
        z = (v[i] - lo) / softness
        w = lo + softness * (z + np.log1p(np.exp(-z)) if z > 0 else np.log1p(np.exp(z)))
        z = (hi - w) / softness
        out[i] = hi - softness * (z + np.log1p(np.exp(-z)) if z > 0 else np.log1p(np.exp(z)))
    return out


# ----------------------------------------------------------------------------------------
# parameters and geometry
# ----------------------------------------------------------------------------------------
@dataclasses.dataclass
class SyntheticParams(Params):
    """Geometry, appearance and acquisition of a synthetic EHT recording.

    Geometry fields left as ``None`` are derived from ``shape_yx`` in ``__post_init__``
    (scaled from the 200 × 500 px defaults) and stored, so ``to_dict()`` always holds the
    concrete values. After changing ``shape_yx`` with :meth:`replace`, pass the geometry
    fields again (or ``None``) to re-derive them.

    Attributes
    ----------
    shape_yx : image size (Y, X) px.
    n_frames : number of frames T.
    fps : frame rate (frames/s).
    pixel_size_um : pixel size (µm/px); 4 µm/px as the real example recording.
    pillar_left_yx, pillar_right_yx : pillar-top centres at rest (px).
    pillar_radius_px : radius of the rigid pillar-top disc (px), dark edge ring included.
    pillar_ring_px : width of the dark ring at the edge of the pillar top (px).
    tissue_width_px : tissue strip width at the centre (px).
    tissue_end_width_px : strip width where it meets the pillars (px).
    tissue_wrap_px : thickness of the tissue wrapped around each pillar (px).
    edge_softness_px : width w (px) of the soft edges (tissue outline, pillar discs), each a
        ½(1 + tanh(d / w)) profile; keep w ≥ 1.5 px so the edges stay band-limited (their
        spectrum falls as exp(−π² w f): ≈ 6e-4 at Nyquist for w = 1.5 px).
    rim_width_px, rim_depth : width (px) and depth (fraction of full scale) of the dark rim
        just inside the tissue edge.
    background_level, tissue_level, pillar_level, pillar_ring_level : mean intensities
        (fraction of full scale: 1 = dtype maximum, or 1.0 for float32).
    centre_darkening : extra darkening of the tissue on its centre line (thicker tissue).
    wrap_darkening : extra darkening of the thick tissue wrapped around the pillars.
    speckle_sigma_px : correlation length (Gaussian σ, px) of the cell-scale speckle.
    speckle_anisotropy : elongation of the speckle along the tissue axis (≥ 1; fibres).
    texture_contrast : std of the tissue speckle (fraction of full scale).
    mottle_sigma_px, mottle_contrast : slower tissue intensity variation (σ px, std).
    background_texture_contrast : std of the faint static background texture.
    pillar_texture_contrast : std of the pillar-top texture.
    max_frequency_cyc_per_px : band limit of every random texture (cycles/px, < 0.5).
    texture_oversample : oversampling of the texture grids (grid spacing 1/oversample px).
    psf_sigma_px : Gaussian PSF σ (px) applied to every rendered frame (0 = none).
    flicker_sigma : std of the per-frame multiplicative illumination flicker (0 = none).
    noise_sigma : std of additive Gaussian noise (fraction of full scale; 0 = none).
    photons_full_scale : shot noise: photo-electrons collected at full scale; each pixel
        becomes Poisson(I · N) / N (0 = none). Applied before the Gaussian (read) noise.
    seed : seed of every random component (textures, flicker, noise).
    dtype : output pixel type, "uint16", "uint8" or "float32".
    """

    shape_yx: tuple = (200, 500)
    n_frames: int = 60
    fps: float = 100.0
    pixel_size_um: float = 4.0
    pillar_left_yx: tuple | None = None
    pillar_right_yx: tuple | None = None
    pillar_radius_px: float | None = None
    pillar_ring_px: float | None = None
    tissue_width_px: float | None = None
    tissue_end_width_px: float | None = None
    tissue_wrap_px: float | None = None
    edge_softness_px: float = 1.5
    rim_width_px: float = 3.0
    rim_depth: float = 0.15
    background_level: float = 0.88
    tissue_level: float = 0.50
    pillar_level: float = 0.86
    pillar_ring_level: float = 0.16
    centre_darkening: float = 0.10
    wrap_darkening: float = 0.28
    speckle_sigma_px: float = 1.6
    speckle_anisotropy: float = 2.5
    texture_contrast: float = 0.06
    mottle_sigma_px: float = 8.0
    mottle_contrast: float = 0.035
    background_texture_contrast: float = 0.015
    pillar_texture_contrast: float = 0.04
    max_frequency_cyc_per_px: float = 0.35
    texture_oversample: int = 2
    psf_sigma_px: float = 0.0
    flicker_sigma: float = 0.0
    noise_sigma: float = 0.0
    photons_full_scale: float = 0.0
    seed: int = 0
    dtype: str = "uint16"

    def __post_init__(self):
        if len(tuple(self.shape_yx)) != 2 or min(self.shape_yx) < 16:
            raise InputError(f"SyntheticParams: shape_yx must be (Y, X) with both ≥ 16 px, got {self.shape_yx}.")
        self.shape_yx = (int(self.shape_yx[0]), int(self.shape_yx[1]))
        H, W = self.shape_yx
        scale = min(H / 200.0, W / 500.0)
        if self.pillar_left_yx is None:
            self.pillar_left_yx = (H / 2.0, 0.12 * W)
        if self.pillar_right_yx is None:
            self.pillar_right_yx = (H / 2.0, 0.88 * W)
        self.pillar_left_yx = (float(self.pillar_left_yx[0]), float(self.pillar_left_yx[1]))
        self.pillar_right_yx = (float(self.pillar_right_yx[0]), float(self.pillar_right_yx[1]))
        if self.pillar_radius_px is None:
            self.pillar_radius_px = 28.0 * scale
        if self.pillar_ring_px is None:
            self.pillar_ring_px = 0.13 * float(self.pillar_radius_px)
        if self.tissue_width_px is None:
            self.tissue_width_px = 64.0 * scale
        if self.tissue_end_width_px is None:
            self.tissue_end_width_px = 2.0 * float(self.tissue_width_px)
        if self.tissue_wrap_px is None:
            self.tissue_wrap_px = 0.45 * float(self.pillar_radius_px)
        for name in ("pillar_radius_px", "pillar_ring_px", "tissue_width_px", "tissue_end_width_px",
                     "tissue_wrap_px", "edge_softness_px", "rim_width_px", "speckle_sigma_px",
                     "mottle_sigma_px"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"SyntheticParams: {name} must be > 0 px, got {v}.")
            setattr(self, name, v)
        if self.edge_softness_px < 1.0:
            warnings.warn(
                f"SyntheticParams: edge_softness_px = {self.edge_softness_px} px < 1 px makes edges alias "
                "(power near Nyquist); sub-pixel ground-truth comparisons will be biased. Use ≥ 1.5 px.",
                AliasingWarning, stacklevel=3)
        if self.pillar_ring_px >= self.pillar_radius_px:
            raise InputError("SyntheticParams: pillar_ring_px must be smaller than pillar_radius_px.")
        if int(self.n_frames) < 1:
            raise InputError(f"SyntheticParams: n_frames must be ≥ 1, got {self.n_frames}.")
        self.n_frames = int(self.n_frames)
        if not float(self.fps) > 0:
            raise InputError(f"SyntheticParams: fps must be > 0 frames/s, got {self.fps}.")
        if not float(self.pixel_size_um) > 0:
            raise InputError(f"SyntheticParams: pixel_size_um must be > 0 µm/px, got {self.pixel_size_um}.")
        if not 0 < float(self.max_frequency_cyc_per_px) < 0.5:
            raise InputError("SyntheticParams: max_frequency_cyc_per_px must be in (0, 0.5) cycles/px "
                             f"(below Nyquist), got {self.max_frequency_cyc_per_px}.")
        if int(self.texture_oversample) < 1:
            raise InputError("SyntheticParams: texture_oversample must be an integer ≥ 1.")
        self.texture_oversample = int(self.texture_oversample)
        if self.speckle_anisotropy < 1:
            raise InputError("SyntheticParams: speckle_anisotropy must be ≥ 1.")
        for name in ("psf_sigma_px", "flicker_sigma", "noise_sigma", "photons_full_scale"):
            if float(getattr(self, name)) < 0:
                raise InputError(f"SyntheticParams: {name} must be ≥ 0.")
        if self.dtype not in _DTYPES:
            raise InputError(f"SyntheticParams: dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}.")
        if np.allclose(self.pillar_left_yx, self.pillar_right_yx):
            raise InputError("SyntheticParams: the two pillar centres coincide.")
        if self.pillar_gap_px <= 2 * self.pillar_radius_px:
            raise InputError("SyntheticParams: the pillars overlap; move them apart or shrink pillar_radius_px.")

    # -- geometry --------------------------------------------------------------------
    @property
    def axis_yx(self) -> np.ndarray:
        """Unit vector (y, x) from the left to the right pillar."""
        d = np.subtract(self.pillar_right_yx, self.pillar_left_yx)
        return d / np.hypot(*d)

    @property
    def perp_yx(self) -> np.ndarray:
        """Unit vector perpendicular to the axis, ``(axis_x, −axis_y)`` (+y for a +x axis)."""
        a = self.axis_yx
        return np.array([a[1], -a[0]])

    @property
    def centre_yx(self) -> np.ndarray:
        """Midpoint between the pillar centres (px)."""
        return 0.5 * (np.asarray(self.pillar_left_yx) + np.asarray(self.pillar_right_yx))

    @property
    def pillar_gap_px(self) -> float:
        """Distance between the pillar centres (px)."""
        return float(np.hypot(*np.subtract(self.pillar_right_yx, self.pillar_left_yx)))

    @property
    def time_s(self) -> np.ndarray:
        """Frame times (s): frame i at i / fps."""
        return np.arange(self.n_frames) / float(self.fps)

    def pillar_centres_yx(self) -> np.ndarray:
        """(2, 2) rest centres [[y_L, x_L], [y_R, x_R]] (px)."""
        return np.array([self.pillar_left_yx, self.pillar_right_yx], float)

    def axial_coords(self, y_px, x_px):
        """(s, n) px: position along the axis from the centre, and across it (along perp)."""
        c, a, p = self.centre_yx, self.axis_yx, self.perp_yx
        dy, dx = np.asarray(y_px, float) - c[0], np.asarray(x_px, float) - c[1]
        return dy * a[0] + dx * a[1], dy * p[0] + dx * p[1]

    def half_width_px(self, s_px):
        """Half width (px) of the tissue strip at axial position ``s`` (narrow centre, flared ends)."""
        L = 0.5 * self.pillar_gap_px
        q = np.clip(np.abs(np.asarray(s_px, float)) / L, 0.0, 1.0)
        return 0.5 * self.tissue_width_px + 0.5 * (self.tissue_end_width_px - self.tissue_width_px) * q**2.5

    def tissue_signed_distance_px(self, y_px, x_px):
        """Approximate signed distance (px) to the tissue outline in reference coordinates.

        Positive inside the tissue, negative outside; the outline is the union (smooth
        maximum) of the bone-shaped strip between the pillar centres and the rings of tissue
        wrapped around each pillar (radius ``pillar_radius_px + tissue_wrap_px``).
        """
        d, _, _ = self._tissue_layer(y_px, x_px)
        return d

    def _shape_constants(self) -> np.ndarray:
        """Packed geometry/shading constants of the tissue-layer kernel."""
        R = self.pillar_radius_px + self.tissue_wrap_px
        return np.array([
            *self.centre_yx, *self.axis_yx, *self.perp_yx, 0.5 * self.pillar_gap_px, R,
            0.5 * self.tissue_width_px, 0.5 * (self.tissue_end_width_px - self.tissue_width_px),
            max(0.5 * self.tissue_end_width_px - R, 4.0),
            *self.pillar_left_yx, *self.pillar_right_yx, self.edge_softness_px, self.rim_depth,
            self.rim_width_px, self.tissue_level, self.centre_darkening, self.wrap_darkening, self.tissue_wrap_px,
        ], float)

    def _tissue_layer(self, y_px, x_px):
        """(signed distance px, alpha, shading without texture) of the tissue at reference positions."""
        y, x = np.broadcast_arrays(np.asarray(y_px, float), np.asarray(x_px, float))
        shape = y.shape
        d, a, v = _tissue_kernel(np.ascontiguousarray(y).ravel(), np.ascontiguousarray(x).ravel(),
                                 self._shape_constants())
        return d.reshape(shape), a.reshape(shape), v.reshape(shape)

    def tissue_mask(self) -> np.ndarray:
        """Bool (Y, X): visible tissue at rest (inside the outline, outside the pillar tops)."""
        yy, xx = np.mgrid[0: self.shape_yx[0], 0: self.shape_yx[1]].astype(float)
        mask = self.tissue_signed_distance_px(yy, xx) > 0
        for cy, cx in (self.pillar_left_yx, self.pillar_right_yx):
            mask &= np.hypot(yy - cy, xx - cx) > self.pillar_radius_px
        return mask

    def pillar_mask(self) -> np.ndarray:
        """uint8 (Y, X) label image at rest: 1 = left pillar top, 2 = right, 0 = elsewhere."""
        yy, xx = np.mgrid[0: self.shape_yx[0], 0: self.shape_yx[1]].astype(float)
        out = np.zeros(self.shape_yx, np.uint8)
        for label, (cy, cx) in ((1, self.pillar_left_yx), (2, self.pillar_right_yx)):
            out[np.hypot(yy - cy, xx - cx) <= self.pillar_radius_px] = label
        return out

    def in_pillar(self, points_yx) -> np.ndarray:
        """(N,) int: 0 for points outside the pillar tops at rest, 1 = left, 2 = right."""
        p = np.atleast_2d(np.asarray(points_yx, float))
        lab = np.zeros(p.shape[0], int)
        for label, (cy, cx) in ((1, self.pillar_left_yx), (2, self.pillar_right_yx)):
            lab[np.hypot(p[:, 0] - cy, p[:, 1] - cx) <= self.pillar_radius_px] = label
        return lab

    def roi_polygon(self, n_points: int = 24, gap_px: float = 2.0) -> np.ndarray:
        """(K, 2) polygon [y, x] px around the tissue strip between the pillars.

        It follows the tissue outline (upper edge left → right, lower edge right → left)
        from ``gap_px`` beyond the left pillar top to ``gap_px`` before the right one.
        """
        L = 0.5 * self.pillar_gap_px
        s_max = L - self.pillar_radius_px - gap_px
        if s_max <= 0:
            raise InputError("SyntheticParams: the pillars leave no tissue between them for an ROI.")
        s = np.linspace(-s_max, s_max, max(int(n_points), 2))
        c, a, p = self.centre_yx, self.axis_yx, self.perp_yx
        # outline position at each s: solve signed distance = 0 along n by bisection
        n_edge = np.empty_like(s)
        for k, sk in enumerate(s):
            lo, hi = 0.0, float(self.shape_yx[0] + self.shape_yx[1])
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                pt = c + sk * a + mid * p
                if self.tissue_signed_distance_px(pt[0], pt[1]) > 0:
                    lo = mid
                else:
                    hi = mid
            n_edge[k] = lo
        upper = c[None] + s[:, None] * a[None] - n_edge[:, None] * p[None]
        lower = c[None] + s[::-1, None] * a[None] + n_edge[::-1, None] * p[None]
        poly = np.concatenate([upper, lower])
        poly[:, 0] = np.clip(poly[:, 0], 0, self.shape_yx[0] - 1)
        poly[:, 1] = np.clip(poly[:, 1], 0, self.shape_yx[1] - 1)
        return poly

    def pillar_points(self) -> dict:
        """{"left": [[y, x]], "right": [[y, x]]} pillar-top centres at rest (px)."""
        return {"left": [list(map(float, self.pillar_left_yx))], "right": [list(map(float, self.pillar_right_yx))]}


# ----------------------------------------------------------------------------------------
# displacement sources
# ----------------------------------------------------------------------------------------
@runtime_checkable
class DisplacementSource(Protocol):
    """Motion of a synthetic recording (see ``docs/architecture.md``)."""

    def displacement_px(self, y_px, x_px, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Forward displacement (dy, dx) px at time t (s) of the material point whose
        reference (rest) position is (y_px, x_px). Arrays of any equal shape."""
        ...

    def pillar_displacement_px(self, t_s) -> np.ndarray:
        """(2, 2): rigid displacement [[dy_L, dx_L], [dy_R, dx_R]] px of the pillar tops."""
        ...

    def global_shift_px(self, t_s) -> np.ndarray:
        """(2,): rigid shift (dy, dx) px of the whole field of view (stage drift)."""
        ...

    def describe(self) -> dict:
        """JSON-serialisable ground-truth description (name, parameters, effects)."""
        ...


#: half width (fraction of L) of the C¹ saturation of the axial displacement at the pillars
_SAT_H = 0.15


def _sat(z, h):
    """C¹ saturation: z for |z| ≤ 1 − h, ±1 for |z| ≥ 1 + h, quadratic blend between."""
    z = np.asarray(z, float)
    a = np.abs(z)
    mid = 1.0 - (1.0 + h - a) ** 2 / (4.0 * h)
    out = np.where(a <= 1.0 - h, a, np.where(a >= 1.0 + h, 1.0, mid))
    return np.sign(z) * out


@numba.njit(cache=True, fastmath=False)
def _analytic_displacement(y, x, c):  # pragma: no cover - compiled
    """Fused kernel of AnalyticContraction.displacement_px (see its docstring for the model)."""
    cy0, cx0, ay, ax, qy, qx, eps, tr = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    ly, lx, ry, rx, r0, aw = c[8], c[9], c[10], c[11], c[12], c[13]
    dly, dlx, dry, drx = c[14], c[15], c[16], c[17]
    L, h = c[18], c[19]
    n = y.size
    uy = np.empty(n)
    ux = np.empty(n)
    for i in range(n):
        yy = y[i] - cy0
        xx = x[i] - cx0
        s = yy * ay + xx * ax
        t = yy * qy + xx * qx
        z = abs(s) / L
        if z <= 1.0 - h:
            sat = z
        elif z >= 1.0 + h:
            sat = 1.0
        else:
            sat = 1.0 - (1.0 + h - z) ** 2 / (4.0 * h)
        us = -eps * L * (sat if s >= 0 else -sat)
        un = -tr * eps * t
        vy = us * ay + un * qy
        vx = us * ax + un * qx
        for k in range(2):
            if k == 0:
                py, px, dy, dx = ly, lx, dly, dlx
            else:
                py, px, dy, dx = ry, rx, dry, drx
            r = np.sqrt((y[i] - py) ** 2 + (x[i] - px) ** 2)
            z = (r - r0) / aw
            if z < 1.0:
                if z <= 0.0:
                    chi = 1.0
                else:
                    chi = 1.0 - z * z * z * (z * (6.0 * z - 15.0) + 10.0)
                vy = vy + chi * (dy - vy)
                vx = vx + chi * (dx - vx)
        uy[i] = vy
        ux[i] = vx
    return uy, ux


class AnalyticContraction:
    """Analytic twitch: axial shortening towards the centre plus transverse narrowing.

    For a reference point at axial coordinate ``s`` (px from the midpoint of the pillars,
    along the axis) and transverse coordinate ``n`` (px, along ``perp_yx``):

        u_lin(s, n, t) = −ε(t) · L · sat(s / L) · axis − transverse_ratio · ε(t) · n · perp,
        ε(t) = peak_displacement_px / (L · sat(1)) · a(t),    L = half the pillar distance (px),

    with ``a(t)`` the twitch normalised to peak 1 (``twitch.tension_kPa / twitch.peak_kPa``)
    and ``sat`` a C¹ saturation (identity for |s| ≤ 0.85 L, constant beyond 1.15 L: tissue
    beyond the pillars does not move more than the pillars). So each pillar moves
    ``peak_displacement_px`` inward at the peak and the axial displacement grows linearly
    from the centre towards the pillars. Around each pillar top the tissue is
    anchored to the pillar: ``u = u_lin + χ_k (d_k − u_lin)``, where ``χ_k = 1`` inside the
    pillar disc and falls smoothly (C²) to 0 over ``anchor_width_px`` beyond its edge, and
    ``d_k = u_lin(pillar centre)`` is the rigid pillar displacement. ``drift_px_per_s``
    adds a global shift ``g(t) = drift · t`` (stage drift, moves the whole image).

    Parameters
    ----------
    params : the recording geometry (pillar centres, radius).
    peak_displacement_px : inward pillar displacement at the (highest) twitch peak (px).
    transverse_ratio : transverse (width-narrowing) strain / axial strain (dimensionless).
    twitch : time course (anything with ``tension_kPa(t_s)``; HillTwitch by default:
        1 Hz, time to peak 130 ms, RT90 230 ms, first onset at 0.1 s).
    drift_px_per_s : global stage drift (dy, dx) px/s.
    anchor_width_px : width (px) of the zone around each pillar top over which the tissue
        displacement blends into the rigid pillar motion (default: tissue_wrap_px + 8).
    """

    def __init__(self, params: SyntheticParams, peak_displacement_px: float = 2.0,
                 transverse_ratio: float = 0.3, twitch=None, drift_px_per_s=(0.0, 0.0),
                 anchor_width_px: float | None = None):
        self.params = params
        self.peak_displacement_px = float(peak_displacement_px)
        self.transverse_ratio = float(transverse_ratio)
        self.twitch = HillTwitch() if twitch is None else twitch
        self.drift_px_per_s = np.asarray(drift_px_per_s, float).reshape(2)
        self.anchor_width_px = float(params.tissue_wrap_px + 8.0 if anchor_width_px is None else anchor_width_px)
        if self.anchor_width_px <= 0:
            raise InputError("AnalyticContraction: anchor_width_px must be > 0.")
        self._L = 0.5 * params.pillar_gap_px
        self._memo: dict[float, float] = {}
        self._peak_norm = self._find_peak_norm()
        # one vectorised twitch evaluation for all frame times (the renderer's queries)
        t_frames = params.time_s
        for t, v in zip(t_frames, self.activation(t_frames)):
            self._memo[float(t)] = float(v)

    def _find_peak_norm(self) -> float:
        """Maximum tension (kPa) of the twitch over the recording (0.1 ms grid).

        The window is [0, max(duration, first onset + 1 s)], so it holds at least one whole
        twitch; overlapping beats (fast pacing) are included, so the pillars reach exactly
        ``peak_displacement_px`` at the highest peak. Falls back on ``peak_kPa`` (or 1) for a
        twitch that is zero throughout.
        """
        tw = self.twitch
        if hasattr(tw, "tension_kPa_values") and hasattr(tw, "time_s"):  # TraceTwitch: piecewise linear
            m = float(np.max(np.abs(np.asarray(tw.tension_kPa_values, float)))) * abs(float(getattr(tw, "scale", 1.0)))
            if m > 0:
                return m
        onset = float(getattr(tw, "onset_s", 0.0) or 0.0)
        # periodic twitches reach their steady overlap within a few beats: 10 s past onset suffice
        t_end = min(max(self.params.n_frames / float(self.params.fps), onset + 1.0), onset + 10.0)
        t = np.arange(0.0, t_end + 1e-4, 1e-4)
        m = float(np.max(np.abs(np.asarray(tw.tension_kPa(t), float))))
        if m > 0:
            return m
        peak = float(getattr(tw, "peak_kPa", 0.0) or 0.0)
        return peak if peak > 0 else 1.0

    def activation(self, t_s) -> np.ndarray:
        """Twitch time course normalised to peak 1 (dimensionless) at times ``t_s`` (s)."""
        t = np.asarray(t_s, float)
        if t.ndim == 0:  # scalar times are memoised: the renderer asks for the same t many times
            key = float(t)
            hit = self._memo.get(key)
            if hit is None:
                hit = float(np.asarray(self.twitch.tension_kPa(np.array([key])), float)[0]) / self._peak_norm
                if len(self._memo) > 4096:
                    self._memo.clear()
                self._memo[key] = hit
            return np.asarray(hit)
        return np.asarray(self.twitch.tension_kPa(t), float) / self._peak_norm

    def strain(self, t_s) -> np.ndarray:
        """Axial shortening strain ε(t) between the pillars (dimensionless, positive = shorter)."""
        return self.peak_displacement_px / (self._L * _sat(1.0, _SAT_H)) * self.activation(t_s)

    def _u_lin(self, y, x, eps):
        p = self.params
        s, n = p.axial_coords(y, x)
        a, q = p.axis_yx, p.perp_yx
        us = -eps * self._L * _sat(np.asarray(s) / self._L, _SAT_H)
        un = -self.transverse_ratio * eps * n
        return us * a[0] + un * q[0], us * a[1] + un * q[1]

    def displacement_px(self, y_px, x_px, t_s):
        y = np.asarray(y_px, float)
        x = np.asarray(x_px, float)
        y, x = np.broadcast_arrays(y, x)
        eps = float(self.strain(float(t_s)))
        if eps == 0.0:
            return np.zeros(y.shape), np.zeros(y.shape)
        p = self.params
        d = self._pillar_disp(eps)
        consts = np.array([*p.centre_yx, *p.axis_yx, *p.perp_yx, eps, self.transverse_ratio,
                           *p.pillar_left_yx, *p.pillar_right_yx, p.pillar_radius_px, self.anchor_width_px,
                           *d.ravel(), self._L, _SAT_H], float)
        uy, ux = _analytic_displacement(np.ascontiguousarray(y).ravel(), np.ascontiguousarray(x).ravel(), consts)
        return uy.reshape(y.shape), ux.reshape(y.shape)

    def _pillar_disp(self, eps):
        c = self.params.pillar_centres_yx()
        uy, ux = self._u_lin(c[:, 0], c[:, 1], eps)
        return np.stack([uy, ux], axis=1)

    def pillar_displacement_px(self, t_s) -> np.ndarray:
        return self._pillar_disp(float(self.strain(float(t_s))))

    def global_shift_px(self, t_s) -> np.ndarray:
        return self.drift_px_per_s * float(t_s)

    def describe(self) -> dict:
        tw = self.twitch.to_dict() if hasattr(self.twitch, "to_dict") else {"type": type(self.twitch).__name__}
        return {
            "name": "AnalyticContraction",
            "peak_displacement_px": self.peak_displacement_px,
            "transverse_ratio": self.transverse_ratio,
            "anchor_width_px": self.anchor_width_px,
            "drift_px_per_s": self.drift_px_per_s.tolist(),
            "twitch": {"type": type(self.twitch).__name__, **tw},
            "twitch_metrics": self.twitch.metrics() if hasattr(self.twitch, "metrics") else None,
            "effects": {},
        }


class RigidShift:
    """Everything (tissue and pillar tops) translated by ``shift_yx_px · a(t)``; background static.

    ``a(t)`` is 1 for all t when ``twitch`` is None, else the twitch normalised to peak 1.
    ``global_shift_yx_px`` (constant) additionally moves the whole image, background
    included. A test/validation source: with it every pixel of the tissue and pillar layers
    moves by the same sub-pixel amount.
    """

    def __init__(self, shift_yx_px=(0.0, 0.0), global_shift_yx_px=(0.0, 0.0), twitch=None):
        self.shift_yx_px = np.asarray(shift_yx_px, float).reshape(2)
        self.global_shift_yx_px = np.asarray(global_shift_yx_px, float).reshape(2)
        self.twitch = twitch

    def _a(self, t_s) -> float:
        if self.twitch is None:
            return 1.0
        peak = getattr(self.twitch, "peak_kPa", 1.0) or 1.0
        return float(self.twitch.tension_kPa(np.asarray([float(t_s)]))[0]) / peak

    def displacement_px(self, y_px, x_px, t_s):
        shape = np.broadcast(np.asarray(y_px), np.asarray(x_px)).shape
        a = self._a(t_s)
        return np.full(shape, self.shift_yx_px[0] * a), np.full(shape, self.shift_yx_px[1] * a)

    def pillar_displacement_px(self, t_s) -> np.ndarray:
        return np.tile(self.shift_yx_px * self._a(t_s), (2, 1))

    def global_shift_px(self, t_s) -> np.ndarray:
        return self.global_shift_yx_px.copy()

    def describe(self) -> dict:
        return {"name": "RigidShift", "shift_yx_px": self.shift_yx_px.tolist(),
                "global_shift_yx_px": self.global_shift_yx_px.tolist(),
                "twitch": None if self.twitch is None else getattr(self.twitch, "to_dict", lambda: {})(),
                "effects": {}}


# ----------------------------------------------------------------------------------------
# ground truth
# ----------------------------------------------------------------------------------------
class GroundTruth:
    """Exact motion of a synthetic recording.

    Parameters
    ----------
    params : the recording parameters.
    source : the displacement source used to render it.
    time_s : frame times (s), default ``params.time_s``.
    """

    def __init__(self, params: SyntheticParams, source: DisplacementSource, time_s=None):
        self.params = params
        self.source = source
        self.time_s = params.time_s if time_s is None else np.asarray(time_s, float)
        self._pillar = np.stack([np.asarray(source.pillar_displacement_px(t), float).reshape(2, 2)
                                 for t in self.time_s])
        self._global = np.stack([np.asarray(source.global_shift_px(t), float).reshape(2) for t in self.time_s])

    @property
    def n_frames(self) -> int:
        return int(self.time_s.size)

    @property
    def pillar_deflection_px(self) -> np.ndarray:
        """(T, 2, 2) rigid pillar-top displacement [[dy_L, dx_L], [dy_R, dx_R]] px per frame,
        relative to rest, without the global shift (the stage moves the pillar bases too)."""
        return self._pillar.copy()

    @property
    def global_shift_px(self) -> np.ndarray:
        """(T, 2) global shift (dy, dx) px of the field of view per frame."""
        return self._global.copy()

    @property
    def pillar_positions_px(self) -> np.ndarray:
        """(T, 2, 2) pillar-top centres in every frame (rest + deflection + global shift), px."""
        return self.params.pillar_centres_yx()[None] + self._pillar + self._global[:, None, :]

    def inward_deflection_px(self) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) (T,) pillar deflection projected inward (left: +axis, right: −axis), px."""
        a = self.params.axis_yx
        return self._pillar[:, 0] @ a, -(self._pillar[:, 1] @ a)

    def layer_of(self, points_yx) -> np.ndarray:
        """(N,) int: what is visible at reference points at rest — 0 background, 1 tissue,
        2 left pillar top, 3 right pillar top (tissue = outline alpha ≥ ½)."""
        p = np.atleast_2d(np.asarray(points_yx, float))
        lab = np.where(self.params.tissue_signed_distance_px(p[:, 0], p[:, 1]) >= 0, 1, 0)
        pil = self.params.in_pillar(p)
        lab[pil > 0] = pil[pil > 0] + 1
        return lab

    def positions_px(self, points_yx, background_static: bool = False) -> np.ndarray:
        """(T, N, 2) true positions (y, x) px in every frame of reference points (N, 2).

        ``p + u(p, t) + g(t)``; points inside a pillar top at rest move rigidly with it.
        With ``background_static=True``, points on the background at rest (outside the
        tissue outline and the pillar tops, see :meth:`layer_of`) move with ``g(t)`` only,
        as the background pixels do.
        """
        p = np.atleast_2d(np.asarray(points_yx, float))
        if p.ndim != 2 or p.shape[1] != 2:
            raise InputError(f"positions_px: expected (N, 2) points (y, x), got shape {p.shape}.")
        lab = self.params.in_pillar(p)
        bg = self.layer_of(p) == 0 if background_static else np.zeros(p.shape[0], bool)
        out = np.empty((self.n_frames, p.shape[0], 2))
        for i, t in enumerate(self.time_s):
            dy, dx = self.source.displacement_px(p[:, 0], p[:, 1], float(t))
            d = np.stack([np.broadcast_to(dy, p.shape[:1]), np.broadcast_to(dx, p.shape[:1])], axis=1)
            for k in (1, 2):
                d[lab == k] = self._pillar[i, k - 1]
            d[bg] = 0.0
            out[i] = p + d + self._global[i]
        return out

    def displacement_px(self, points_yx) -> np.ndarray:
        """(T, N, 2) true displacement from rest (incl. global shift), px."""
        p = np.atleast_2d(np.asarray(points_yx, float))
        return self.positions_px(p) - p[None]

    def force_uN(self, k_uN_per_um, k_right_uN_per_um: float | None = None) -> ForceTrace:
        """Pillar deflection (µm, inward positive) and force (µN) for pillar stiffness k (µN/µm).

        ``k_uN_per_um`` may be a scalar (both pillars) or a pair (left, right).
        """
        if k_right_uN_per_um is None:
            k = np.broadcast_to(np.asarray(k_uN_per_um, float), (2,))
            kl, kr = float(k[0]), float(k[1])
        else:
            kl, kr = float(k_uN_per_um), float(k_right_uN_per_um)
        dl, dr = self.inward_deflection_px()
        px = self.params.pixel_size_um
        return ForceTrace(time_s=self.time_s.copy(), deflection_left_um=dl * px, deflection_right_um=dr * px,
                          stiffness_left_uN_per_um=kl, stiffness_right_uN_per_um=kr)

    def describe(self) -> dict:
        """JSON-serialisable description: params, source, per-frame pillar/global motion."""
        dl, dr = self.inward_deflection_px()
        return {
            "params": self.params.to_dict(),
            "source": self.source.describe(),
            "axis_yx": self.params.axis_yx.tolist(),
            "pillars_rest_yx_px": self.params.pillar_centres_yx().tolist(),
            "time_s": self.time_s.tolist(),
            "pillar_displacement_px": self._pillar.tolist(),
            "global_shift_px": self._global.tolist(),
            "deflection_left_px": dl.tolist(),
            "deflection_right_px": dr.tolist(),
            "peak_deflection_left_px": float(np.max(dl)) if dl.size else 0.0,
            "peak_deflection_right_px": float(np.max(dr)) if dr.size else 0.0,
            "reference_frame": 0,
            "conventions": "image (y, x) px; deflection inward positive, without global shift; "
                           "positions = p + u(p, t) + global_shift(t)",
        }


# ----------------------------------------------------------------------------------------
# textures and rendering
# ----------------------------------------------------------------------------------------
class _SplineTexture:
    """A continuous function on the plane: cubic B-spline through band-limited grid values.

    The grid covers [−margin, Y + margin) × [−margin, X + margin) px with spacing
    1/oversample px; outside, the spline is mirrored (still continuous).
    """

    def __init__(self, values: np.ndarray, margin_px: float, oversample: int):
        self.margin = float(margin_px)
        self.os = int(oversample)
        self.coeffs = ndimage.spline_filter(values.astype(np.float64), order=3, mode="mirror")

    def __call__(self, y, x) -> np.ndarray:
        y = np.asarray(y, float)
        x = np.asarray(x, float)
        coords = np.stack([(y.ravel() + self.margin) * self.os, (x.ravel() + self.margin) * self.os])
        v = ndimage.map_coordinates(self.coeffs, coords, order=3, mode="mirror", prefilter=False)
        return v.reshape(np.broadcast(y, x).shape)


def _band_limited_noise(rng, shape, os, sigma_along, sigma_across, axis_yx, fmax, highpass_sigma=None):
    """Unit-std Gaussian random field on a grid of spacing 1/os px.

    Amplitude spectrum exp(−2π²(σ_a² f_a² + σ_n² f_n²)) (f in cycles/px, a/n along/across
    ``axis_yx``), optionally high-passed, times a raised-cosine window that is 1 below
    0.75·fmax and 0 above fmax (cycles/px): the field is strictly band-limited.
    """
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0], d=1.0 / os)[:, None]
    fx = np.fft.rfftfreq(shape[1], d=1.0 / os)[None, :]
    fa = fy * axis_yx[0] + fx * axis_yx[1]
    fn = fy * axis_yx[1] - fx * axis_yx[0]
    amp = np.exp(-2.0 * np.pi**2 * (sigma_along**2 * fa**2 + sigma_across**2 * fn**2))
    fr = np.hypot(fy, fx)
    if highpass_sigma is not None:
        amp *= 1.0 - np.exp(-2.0 * np.pi**2 * highpass_sigma**2 * fr**2)
    f0 = 0.75 * fmax
    win = np.where(fr <= f0, 1.0, np.where(fr >= fmax, 0.0, 0.5 * (1 + np.cos(np.pi * (fr - f0) / (fmax - f0)))))
    field = np.fft.irfft2(np.fft.rfft2(white) * amp * win, s=shape)
    sd = field.std()
    return field / sd if sd > 0 else field


class _Scene:
    """The continuous reference scene of a synthetic recording (textures + shapes)."""

    def __init__(self, params: SyntheticParams, margin_px: float = 24.0):
        p = params
        self.p = p
        rng = np.random.default_rng(np.random.SeedSequence([int(p.seed), 0x5EED]))
        os_ = p.texture_oversample
        H, W = p.shape_yx
        self.margin = float(margin_px)
        gshape = (int(np.ceil((H + 2 * margin_px) * os_)), int(np.ceil((W + 2 * margin_px) * os_)))
        ax = p.axis_yx
        fmax = p.max_frequency_cyc_per_px
        sp = p.speckle_sigma_px
        speckle = _band_limited_noise(rng, gshape, os_, sp * p.speckle_anisotropy, sp, ax, fmax,
                                      highpass_sigma=4.0 * sp * p.speckle_anisotropy)
        mottle = _band_limited_noise(rng, gshape, os_, p.mottle_sigma_px * 1.5, p.mottle_sigma_px, ax, fmax)
        tissue_tex = p.texture_contrast * speckle + p.mottle_contrast * mottle
        bg = _band_limited_noise(rng, gshape, os_, 6.0, 6.0, ax, fmax)
        bg2 = _band_limited_noise(rng, gshape, os_, 1.5, 1.5, ax, fmax)
        bg_tex = p.background_texture_contrast * (0.8 * bg + 0.6 * bg2)
        pil = _band_limited_noise(rng, gshape, os_, 1.8, 1.8, ax, fmax)
        pil_tex = p.pillar_texture_contrast * pil
        self.tissue_tex = _SplineTexture(tissue_tex, margin_px, os_)
        self.bg_tex = _SplineTexture(bg_tex, margin_px, os_)
        self.pillar_tex = _SplineTexture(pil_tex, margin_px, os_)
        # a fixed random phase for the concentric pattern of each pillar top
        self.pillar_phase = rng.uniform(0, 2 * np.pi, size=2)
        self.cache: dict = {}

    # -- layers (all functions of their own reference coordinates) ---------------------
    def background(self, y, x):
        return self.p.background_level + self.bg_tex(y, x)

    def tissue(self, y, x):
        """(value, alpha) of the tissue layer at reference positions (px).

        The value is only evaluated where alpha > 1e-12 (elsewhere it is 0 and unused).
        """
        p = self.p
        y, x = np.broadcast_arrays(np.asarray(y, float), np.asarray(x, float))
        d, alpha, val = p._tissue_layer(y, x)
        m = d > -14.0 * p.edge_softness_px  # tanh(-14) ⇒ alpha < 1e-12 outside
        if np.any(m):
            val[m] += self.tissue_tex(y[m], x[m])
        return val, alpha

    def pillar(self, k: int, y, x):
        """(value, alpha) of pillar top ``k`` (0 = left, 1 = right) at its reference positions."""
        p = self.p
        cy, cx = p.pillar_centres_yx()[k]
        r = np.hypot(np.asarray(y) - cy, np.asarray(x) - cx)
        R = p.pillar_radius_px
        alpha = _smoothstep(R - r, p.edge_softness_px)
        ring = _smoothstep(r - (R - p.pillar_ring_px), p.edge_softness_px)
        # bright top with a gentle radial falloff and faint concentric ripples, dark edge ring
        top = (p.pillar_level - 0.10 * (r / R) ** 2
               + 0.02 * np.cos(2 * np.pi * r / 7.0 + self.pillar_phase[k]) * np.exp(-(r / R) ** 2)
               + self.pillar_tex(y - cy + (k + 1) * 7.3, x - cx + 11.1 * (k + 1)))
        val = top * (1 - ring) + p.pillar_ring_level * ring
        return val, alpha


def _inverse_map(source: DisplacementSource, y, x, t_s, tol=INVERSE_TOL_PX, max_iter=INVERSE_MAX_ITER,
                 relevant: Callable | None = None):
    """Reference positions X with X + u(X, t) = (y, x) by fixed-point iteration (px).

    Iterates ``X ← x − u(X, t)`` over all points until every update is below ``tol`` (px).
    If that fails within ``max_iter`` iterations and ``relevant()`` is given (returning a
    bool mask, shaped like ``y``, of the points whose solution matters, e.g. the pixels that
    can show tissue), only the relevant points must have converged (the others are returned
    at −1e9 px, far outside any tissue); otherwise :class:`InputError` is raised.
    Returns (Y, X, iterations).
    """
    y = np.asarray(y, float)
    x = np.asarray(x, float)
    Y = y.copy()
    X = x.copy()
    err = np.inf
    upd = None
    for it in range(max_iter):
        dy, dx = source.displacement_px(Y, X, t_s)
        Yn = y - dy
        Xn = x - dx
        upd = np.maximum(np.abs(Yn - Y), np.abs(Xn - X))
        err = float(upd.max()) if upd.size else 0.0
        Y, X = Yn, Xn
        if err < tol:
            return Y, X, it + 1
    if relevant is not None and upd is not None:
        unconverged = upd >= tol
        bad = unconverged & np.asarray(relevant(), bool)
        if not bad.any():
            # irrelevant, unconverged points: send them far outside the scene (tissue alpha 0)
            Y[unconverged] = -1e9
            X[unconverged] = -1e9
            return Y, X, max_iter
        err = float(upd[bad].max())
    raise InputError(
        f"synthetic: the inverse map did not converge at t = {t_s:.4f} s (last update {err:.2e} px after "
        f"{max_iter} iterations); the displacement gradient is too large (≥ 1 means folding). "
        "Reduce the displacement amplitude."
    )


def _can_show_tissue(scene: _Scene, source: DisplacementSource, yb, xb, t_s) -> np.ndarray:
    """Bool mask of the pixels (reference-frame positions ``yb, xb`` after removing the
    global shift) that can show tissue at time t: within 14 edge widths + 1.5 D + 2 px of
    the rest outline, D = the largest tissue displacement at t (sampled every 3 px)."""
    p = scene.p
    samples = scene.cache.get("tissue_samples")
    if samples is None:
        yy, xx = np.mgrid[0: p.shape_yx[0]: 3, 0: p.shape_yx[1]: 3].astype(float)
        m = p.tissue_signed_distance_px(yy, xx) > -2.0
        samples = (yy[m], xx[m])
        scene.cache["tissue_samples"] = samples
    dy, dx = source.displacement_px(samples[0], samples[1], t_s)
    D = float(np.max(np.hypot(dy, dx))) if np.size(dy) else 0.0
    return p.tissue_signed_distance_px(yb, xb) > -(14.0 * p.edge_softness_px + 1.5 * D + 2.0)


def render_frame(scene: _Scene, source: DisplacementSource, t_s: float, stats: dict | None = None) -> np.ndarray:
    """Noise-free frame (Y, X) float64 at time ``t_s`` (s), intensities in full-scale units."""
    p = scene.p
    H, W = p.shape_yx
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    g = np.asarray(source.global_shift_px(t_s), float).reshape(2)
    yb, xb = yy - g[0], xx - g[1]
    key = (float(g[0]), float(g[1]))
    cached = scene.cache.get("background")
    if cached is not None and cached[0] == key:
        img = cached[1].copy()
    else:
        img = scene.background(yb, xb)
        scene.cache["background"] = (key, img.copy())
    # tissue: inverse map of every pixel (only pixels that can show tissue must converge)
    Yr, Xr, n_it = _inverse_map(source, yb, xb, t_s, relevant=lambda: _can_show_tissue(scene, source, yb, xb, t_s))
    tv, ta = scene.tissue(Yr, Xr)
    img = img * (1 - ta) + tv * ta
    # pillar tops: rigid
    d = np.asarray(source.pillar_displacement_px(t_s), float).reshape(2, 2)
    R = p.pillar_radius_px + 4 * p.edge_softness_px + 2
    for k in range(2):
        c = p.pillar_centres_yx()[k] + d[k] + g
        y0, y1 = max(int(np.floor(c[0] - R)), 0), min(int(np.ceil(c[0] + R)) + 1, H)
        x0, x1 = max(int(np.floor(c[1] - R)), 0), min(int(np.ceil(c[1] + R)) + 1, W)
        if y0 >= y1 or x0 >= x1:
            continue
        py = yb[y0:y1, x0:x1] - d[k, 0]
        px = xb[y0:y1, x0:x1] - d[k, 1]
        pv, pa = scene.pillar(k, py, px)
        sub = img[y0:y1, x0:x1]
        img[y0:y1, x0:x1] = sub * (1 - pa) + pv * pa
    if stats is not None:
        stats["iterations"] = max(stats.get("iterations", 0), n_it)
    return _soft_range_kernel(img.ravel(), 0.02, 0.98, 0.02).reshape(img.shape)


# ----------------------------------------------------------------------------------------
# recording
# ----------------------------------------------------------------------------------------
@dataclasses.dataclass
class SyntheticRecording:
    """A rendered synthetic recording and its ground truth.

    Attributes
    ----------
    frames : (T, Y, X) array of ``params.dtype``.
    fps : frame rate (frames/s).
    pixel_size_um : µm/px.
    params : the :class:`SyntheticParams`.
    source : the displacement source.
    truth : :class:`GroundTruth`.
    info : rendering statistics (time, inverse-map iterations).
    """

    frames: np.ndarray
    fps: float
    pixel_size_um: float
    params: SyntheticParams
    source: DisplacementSource
    truth: GroundTruth
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def video(self):
        """The frames as a :class:`~napari_eht_vp.core.video.Video` (fps, µm/px set)."""
        from .video import Video

        v = Video.from_array(self.frames, fps=self.fps, pixel_size_um=self.pixel_size_um)
        v.metadata["format"] = "synthetic"
        v.metadata["synthetic"] = {"seed": self.params.seed, "source": self.source.describe().get("name")}
        return v

    def save(self, out_dir) -> Path:
        """Write ``video.tif``, ``truth.json``, ``truth_pillars.csv``, ``roi.json``, ``pillars.json``.

        ``roi.json`` ([[y, x], ...] px) and ``pillars.json`` ({"left": [[y, x]], "right":
        [[y, x]]} px) are the input formats of ``eht-vp track --roi ROI.json --pillars P.json``.
        """
        from .video import write_tiff

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_tiff(out / "video.tif", self.frames, fps=self.fps, pixel_size_um=self.pixel_size_um)
        desc = self.truth.describe()
        desc["software"] = _software()
        desc["video"] = {"file": "video.tif", "shape": list(self.frames.shape), "dtype": str(self.frames.dtype),
                         "fps": self.fps, "pixel_size_um": self.pixel_size_um}
        desc["info"] = self.info
        write_json(out / "truth.json", desc)
        write_json(out / "roi.json", self.params.roi_polygon().tolist())
        write_json(out / "pillars.json", self.params.pillar_points())
        T = self.truth
        pd = T.pillar_deflection_px
        gs = T.global_shift_px
        dl, dr = T.inward_deflection_px()
        pos = T.pillar_positions_px
        px = self.pixel_size_um
        cols = {
            "frame": np.arange(T.n_frames), "time_s": T.time_s,
            "left_y_px": pos[:, 0, 0], "left_x_px": pos[:, 0, 1],
            "right_y_px": pos[:, 1, 0], "right_x_px": pos[:, 1, 1],
            "left_dy_px": pd[:, 0, 0], "left_dx_px": pd[:, 0, 1],
            "right_dy_px": pd[:, 1, 0], "right_dx_px": pd[:, 1, 1],
            "deflection_left_px": dl, "deflection_right_px": dr,
            "deflection_left_um": dl * px, "deflection_right_um": dr * px,
            "global_dy_px": gs[:, 0], "global_dx_px": gs[:, 1],
        }
        buf = io.StringIO()
        buf.write(",".join(cols) + "\n")
        fmt = ["%d"] + ["%.9g"] * (len(cols) - 1)
        np.savetxt(buf, np.column_stack(list(cols.values())) + 0.0, delimiter=",", fmt=fmt)  # + 0.0: no "-0"
        atomic_write_text(out / "truth_pillars.csv", buf.getvalue())
        return out


def _software() -> dict:
    from .. import __version__

    return {"name": "napari-eht-vp", "version": __version__}


def _to_dtype(img: np.ndarray, dtype: str) -> np.ndarray:
    if dtype == "float32":
        return img.astype(np.float32)
    info = np.iinfo(_DTYPES[dtype])
    return np.clip(np.rint(img * info.max), 0, info.max).astype(_DTYPES[dtype])


def generate(params: SyntheticParams | None = None, source: DisplacementSource | None = None,
             progress: Callable[[int, int], None] | None = None) -> SyntheticRecording:
    """Render a synthetic recording.

    Parameters
    ----------
    params : geometry/appearance/acquisition (default ``SyntheticParams()``).
    source : any :class:`DisplacementSource`; default ``AnalyticContraction(params)``
        (2 px inward pillar displacement at the twitch peak).
    progress : optional callback ``progress(done, total)`` after each frame.

    Returns
    -------
    SyntheticRecording with frames (T, Y, X) of ``params.dtype`` and exact ground truth.
    """
    params = SyntheticParams() if params is None else params
    source = AnalyticContraction(params) if source is None else source
    for name in ("displacement_px", "pillar_displacement_px", "global_shift_px", "describe"):
        if not callable(getattr(source, name, None)):
            raise InputError(f"generate: the source {type(source).__name__} lacks {name}(); "
                             "it must implement the DisplacementSource protocol.")
    t0 = time.perf_counter()
    scene = _Scene(params)
    t_s = params.time_s
    H, W = params.shape_yx
    out = np.empty((params.n_frames, H, W), dtype=_DTYPES[params.dtype])
    rng = np.random.default_rng(np.random.SeedSequence([int(params.seed), 0xF11C]))
    flicker = 1.0 + params.flicker_sigma * rng.standard_normal(params.n_frames) if params.flicker_sigma > 0 \
        else np.ones(params.n_frames)
    stats: dict = {}
    for i, t in enumerate(t_s):
        img = render_frame(scene, source, float(t), stats)
        if params.psf_sigma_px > 0:
            img = ndimage.gaussian_filter(img, params.psf_sigma_px, mode="nearest")
        img = img * flicker[i]
        if params.photons_full_scale > 0:
            n_ph = float(params.photons_full_scale)
            img = rng.poisson(np.clip(img, 0.0, None) * n_ph) / n_ph
        if params.noise_sigma > 0:
            img = img + params.noise_sigma * rng.standard_normal(img.shape)
        out[i] = _to_dtype(img, params.dtype)
        if progress is not None:
            progress(i + 1, params.n_frames)
    truth = GroundTruth(params, source, t_s)
    info = {"render_time_s": time.perf_counter() - t0, "max_inverse_iterations": stats.get("iterations", 0),
            "inverse_tolerance_px": INVERSE_TOL_PX, "flicker": flicker.tolist()}
    return SyntheticRecording(frames=out, fps=float(params.fps), pixel_size_um=float(params.pixel_size_um),
                              params=params, source=source, truth=truth, info=info)


def sample_recording(n_frames: int = 60, shape_yx=(200, 500), seed: int = 0) -> SyntheticRecording:
    """Small synthetic recording (default 60 frames of 200 × 500 px at 100 fps, one twitch
    with 2 px peak pillar displacement, slight noise) for napari's File ▸ Open Sample."""
    params = SyntheticParams(shape_yx=tuple(shape_yx), n_frames=int(n_frames), seed=int(seed), noise_sigma=0.004)
    return generate(params, AnalyticContraction(params, peak_displacement_px=2.0))


def params_from_json(path) -> tuple[SyntheticParams, dict]:
    """Read a synthetic parameter file: either SyntheticParams fields, or
    ``{"synthetic": {...}, "source": {...AnalyticContraction options...}}``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read the parameter file ({exc}).") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object.")
    if "synthetic" in data or "source" in data:
        extra = sorted(set(data) - {"synthetic", "source"})
        if extra:
            raise InputError(f"{path}: unknown top-level key(s) {extra}; use 'synthetic' and 'source'.")
        return SyntheticParams.from_dict(data.get("synthetic") or {}), dict(data.get("source") or {})
    return SyntheticParams.from_dict(data), {}
