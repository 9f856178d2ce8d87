"""Parameters and geometry of a synthetic recording: :class:`SyntheticParams`.

The tissue outline is an analytic smooth function (a "bone"-shaped strip between the pillar
centres, flaring towards them, united with a ring of tissue wrapped around each pillar); its
signed distance, soft-edge alpha and untextured shading come from one compiled kernel.
"""

from __future__ import annotations

import dataclasses
import warnings

import numba
import numpy as np

from ..errors import AliasingWarning, InputError
from ..params import Params

#: pixel types a recording can be rendered to
PIXEL_DTYPES = {"uint8": np.uint8, "uint16": np.uint16, "float32": np.float32}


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

    param_prefix = "synthetic"

    def __post_init__(self):
        if len(tuple(self.shape_yx)) != 2 or min(self.shape_yx) < 16:
            raise InputError(f"SyntheticParams: shape_yx must be (Y, X) with both ≥ 16 px, got {self.shape_yx}.",
                             param=self.param_of("shape_yx"))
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
                raise InputError(f"SyntheticParams: {name} must be > 0 px, got {v}.", param=self.param_of(name))
            setattr(self, name, v)
        if self.edge_softness_px < 1.0:
            warnings.warn(AliasingWarning(
                f"SyntheticParams: edge_softness_px = {self.edge_softness_px} px < 1 px makes edges alias "
                "(power near Nyquist); sub-pixel ground-truth comparisons will be biased. Use ≥ 1.5 px.",
                param=self.param_of("edge_softness_px")), stacklevel=3)
        if self.pillar_ring_px >= self.pillar_radius_px:
            raise InputError("SyntheticParams: pillar_ring_px must be smaller than pillar_radius_px.",
                             param=self.param_of("pillar_ring_px"))
        if not (np.isfinite(float(self.n_frames)) and int(self.n_frames) >= 1):
            raise InputError(f"SyntheticParams: n_frames must be ≥ 1, got {self.n_frames}.",
                             param=self.param_of("n_frames"))
        self.n_frames = int(self.n_frames)
        if not float(self.fps) > 0:
            raise InputError(f"SyntheticParams: fps must be > 0 frames/s, got {self.fps}.", param="fps")
        if not float(self.pixel_size_um) > 0:
            raise InputError(f"SyntheticParams: pixel_size_um must be > 0 µm/px, got {self.pixel_size_um}.",
                             param="pixel_size_um")
        if not 0 < float(self.max_frequency_cyc_per_px) < 0.5:
            raise InputError("SyntheticParams: max_frequency_cyc_per_px must be in (0, 0.5) cycles/px "
                             f"(below Nyquist), got {self.max_frequency_cyc_per_px}.",
                             param=self.param_of("max_frequency_cyc_per_px"))
        if not (np.isfinite(float(self.texture_oversample)) and int(self.texture_oversample) >= 1):
            raise InputError("SyntheticParams: texture_oversample must be an integer ≥ 1.",
                             param=self.param_of("texture_oversample"))
        self.texture_oversample = int(self.texture_oversample)
        if not self.speckle_anisotropy >= 1:
            raise InputError("SyntheticParams: speckle_anisotropy must be ≥ 1.",
                             param=self.param_of("speckle_anisotropy"))
        for name in ("psf_sigma_px", "flicker_sigma", "noise_sigma", "photons_full_scale"):
            if not float(getattr(self, name)) >= 0:
                raise InputError(f"SyntheticParams: {name} must be ≥ 0.", param=self.param_of(name))
        if self.dtype not in PIXEL_DTYPES:
            raise InputError(f"SyntheticParams: dtype must be one of {sorted(PIXEL_DTYPES)}, got {self.dtype!r}.",
                             param=self.param_of("dtype"))
        if np.allclose(self.pillar_left_yx, self.pillar_right_yx):
            raise InputError("SyntheticParams: the two pillar centres coincide.",
                             param=(self.param_of("pillar_left_yx"), self.param_of("pillar_right_yx")))
        if self.pillar_gap_px <= 2 * self.pillar_radius_px:
            raise InputError("SyntheticParams: the pillars overlap; move them apart or shrink pillar_radius_px.",
                             param=(self.param_of("pillar_left_yx"), self.param_of("pillar_right_yx"),
                                    self.param_of("pillar_radius_px")))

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
        d, _, _ = self.tissue_layer(y_px, x_px)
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

    def tissue_layer(self, y_px, x_px):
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
