"""Pillar tracking with sub-pixel precision, deflection and force.

Each pillar is given by one or more points on its top (px, at rest). Around every point a
disc of radius ``radius_px`` (on the pillar top, inside its edge) is tracked as a *rigid* patch against
the reference (rest) frame; the pillar's displacement is the mean over its points.

Methods (``PillarParams.method``)
---------------------------------
``"template"``
    Sub-pixel template matching by robust Gauss–Newton (Lucas–Kanade) minimisation of
    Σ_p w_p (I_t(p + d) − I_ref(p) − c)² over the disc: a translation d (px) and a
    brightness offset c, cubic-spline interpolation of I_t, Huber weights w_p (pixels that
    do not move with the pillar — background, tissue — are down-weighted), warm-started
    from the neighbouring frame. Precision: ``docs/tracking.md`` (``benchmarks/bench_tracking.py``).
``"phase"``
    Phase correlation of the windowed patch with the reference patch, upsampled 100×
    (``skimage.registration.phase_cross_correlation``); biased when the window also holds
    static background.
``"flow"``
    Mean optical flow over the disc pixels (the same flow as the virtual particles).
``"auto"`` (default)
    ``"template"``: the most accurate on synthetic ground truth (see docs/tracking.md).

Deflection and force
--------------------
The deflection is the pillar displacement relative to the reference frame projected on the
inward direction: left pillar +axis, right pillar −axis (contraction → positive), with the
axis from the left to the right pillar at rest. Force F = k·δ with k (µN/µm) given or from
the geometry (:func:`pillar_stiffness_from_geometry`). Without a stiffness only deflections are
returned (the force columns stay empty, and :func:`force_trace` warns once).
"""

from __future__ import annotations

import dataclasses
import io
import warnings
from pathlib import Path

import numpy as np
from scipy import ndimage as ndi

from .atomic import atomic_write_text
from .errors import InputError, NoStiffnessWarning, PillarEdgeWarning, require_positive
from .frames import frame_shape, n_frames, read_frame
from .geometry import axis_from_points, crop_box, disc_points, estimate_pillar_radius
from .params import Params, ui

__all__ = [
    "PILLAR_METHODS", "PillarParams", "PillarTracks", "pillar_stiffness_from_geometry",
    "pillar_points_from_mask", "track_pillars", "track_patch_template", "track_patch_phase",
    "disc_points", "NoStiffnessWarning", "ForceTrace", "FORCE_COLUMNS", "PillarDisc", "resolve_discs",
    "PillarEdgeWarning", "estimate_pillar_radius", "force_trace", "resolve_radius",
]

PILLAR_METHODS = ("auto", "template", "phase", "flow")
#: what "auto" resolves to (chosen from the measurements in docs/tracking.md)
AUTO_METHOD = "template"


def pillar_stiffness_from_geometry(
    E_MPa: float, height_um: float, force_location_um: float | None = None,
    diameter_um: float | None = None, width_um: float | None = None, thickness_um: float | None = None,
) -> float:
    """Bending stiffness (µN/µm) of a cantilever pillar loaded at height a.

    k = 6 E I / (a² (3L − a)), I = π d⁴ / 64 (round, diameter d) or w t³ / 12 (rectangular,
    width w, thickness t in the bending direction = along the tissue axis). L = pillar height
    (µm), a = height of the force above the base (µm, default L = load at the top), E in MPa
    (1 MPa = 1 µN/µm²). The deflection is that of the top. For a = L this is 3EI/L³.
    """
    if E_MPa is None or not E_MPa > 0:
        raise InputError(f"Pillar Young's modulus must be > 0 MPa (got {E_MPa}); PDMS is ~1.6 MPa.",
                         param=PillarParams.param_of("E_MPa"))
    if height_um is None or not height_um > 0:
        raise InputError(f"Pillar height must be > 0 µm (got {height_um}).", param=PillarParams.param_of("height_um"))
    a = float(height_um if force_location_um is None else force_location_um)
    L = float(height_um)
    if not 0 < a <= L:
        raise InputError(f"Force location a = {a} µm must lie in (0, L = {L}] µm above the pillar base.",
                         param=(PillarParams.param_of("force_location_um"), PillarParams.param_of("height_um")))
    if diameter_um is not None:
        if not diameter_um > 0:
            raise InputError("Pillar diameter must be > 0 µm.", param=PillarParams.param_of("diameter_um"))
        inertia = np.pi * float(diameter_um) ** 4 / 64.0
    elif width_um is not None and thickness_um is not None:
        if not (width_um > 0 and thickness_um > 0):
            raise InputError("Pillar width and thickness must be > 0 µm.",
                             param=(PillarParams.param_of("width_um"), PillarParams.param_of("thickness_um")))
        inertia = float(width_um) * float(thickness_um) ** 3 / 12.0
    else:
        raise InputError("Pillar geometry needs diameter_um (round) or width_um and thickness_um (rectangular).",
                         param=tuple(PillarParams.param_of(n) for n in ("diameter_um", "width_um", "thickness_um")))
    return float(6.0 * float(E_MPa) * inertia / (a * a * (3.0 * L - a)))


@dataclasses.dataclass
class PillarParams(Params):
    """Pillar points, stiffness and tracking method.

    left, right : lists of [y, x] px points on each pillar top at rest: anywhere on the top
        (its circle is found from the point, :func:`resolve_discs`), or the disc centres when
        ``radius_px`` is given.
    stiffness_uN_per_um : pillar stiffness k (µN/µm), left (and right unless
        ``stiffness_right_uN_per_um`` is given).
    E_MPa, height_um, force_location_um, diameter_um, width_um, thickness_um : geometry, used
        when no stiffness is given (see :func:`pillar_stiffness_from_geometry`).
    method : "auto" | "template" | "phase" | "flow".
    radius_px : radius (px) of the tracked disc, the points then being the centres. None
        (default) = automatic: ``edge_fraction`` × the radius of the pillar-top edge fitted
        around each point (:func:`core.pillar_tops.fit_pillar_top`). The disc then stays on
        the rigid pillar top: what lies near or outside its edge (tissue wrapped around or
        lying over the rim, the out-of-focus pillar body, which bends less than the top) does
        not follow the top and biases the estimate low (measured in docs/tracking.md).
    edge_fraction : see ``radius_px``; keep it below about 0.8 so the disc stays on the rigid
        top (why 0.75: docs/reliability.md).
    max_radius_px : largest pillar radius considered by the automatic search (px).
    """

    left: list | None = ui(None, label="left pillar points", unit="px", advanced=True,
                           help="[y, x] points on the left pillar top at rest.")
    right: list | None = ui(None, label="right pillar points", unit="px", advanced=True,
                            help="[y, x] points on the right pillar top at rest.")
    stiffness_uN_per_um: float | None = ui(None, label="pillar stiffness", unit="µN/µm", min=0, max=1e6, none="unknown",
                                           help="Bending stiffness k of the pillars: force = k × deflection. Unknown: "
                                                "from the geometry (Advanced) if given, else only deflections.")
    stiffness_right_uN_per_um: float | None = ui(None, label="right pillar stiffness", unit="µN/µm", min=0, max=1e6,
                                                 none="same as left", advanced=True,
                                                 help="Only when the right pillar differs from the left one.")
    E_MPa: float | None = ui(None, label="pillar Young's modulus", unit="MPa", min=0, max=1e6, none="unknown",
                             advanced=True, help="Pillar material (PDMS: about 1–2 MPa); with the geometry below it "
                                                 "gives the stiffness when none is entered.")
    height_um: float | None = ui(None, label="pillar height", unit="µm", min=0, max=1e6, none="unknown",
                                 advanced=True, help="Pillar length from its base to its top.")
    force_location_um: float | None = ui(None, label="height of the tissue on the pillar", unit="µm", min=0, max=1e6,
                                         none="the top", advanced=True,
                                         help="Where the tissue pulls on the pillar, from its base.")
    diameter_um: float | None = ui(None, label="pillar diameter", unit="µm", min=0, max=1e6, none="unknown",
                                   advanced=True, help="Diameter of a round pillar.")
    width_um: float | None = ui(None, label="pillar width", unit="µm", min=0, max=1e6, none="unknown",
                                advanced=True, help="Width of a rectangular pillar (instead of a diameter).")
    thickness_um: float | None = ui(None, label="pillar thickness", unit="µm", min=0, max=1e6, none="unknown",
                                    advanced=True, help="Thickness of a rectangular pillar along the tissue axis.")
    method: str = ui("auto", label="pillar tracking method", choices=PILLAR_METHODS, advanced=True,
                     help="auto (= template matching) suits most recordings; phase and flow are alternatives to "
                          "compare with.")
    radius_px: float | None = ui(None, label="tracked disc radius", unit="px", min=1, max=5000, none="automatic",
                                 advanced=True, help="Radius of the disc tracked on each pillar top. Automatic: a "
                                                     "fraction (below) of the top's fitted edge.")
    edge_fraction: float = ui(0.75, label="disc size (fraction of the top)", min=0.05, max=1.5, step=0.05,
                              advanced=True, help="Automatic disc radius as a fraction of the pillar top's radius; "
                                                  "keep it below 0.8 so the disc stays on the rigid top.")
    max_radius_px: float = ui(80.0, label="largest pillar radius", unit="px", min=1, max=5000, advanced=True,
                              help="Largest pillar-top radius the automatic search considers.")

    param_prefix = "pillars"

    def validate(self, shape_yx=None) -> "PillarParams":
        if self.method not in PILLAR_METHODS:
            raise InputError(f"Pillar method must be one of {PILLAR_METHODS}, got {self.method!r}.",
                             param=self.param_of("method"))
        if self.radius_px is not None and not self.radius_px >= 1:
            raise InputError(f"Pillar patch radius must be >= 1 px (got {self.radius_px}).",
                             param=self.param_of("radius_px"))
        if not 0 < self.edge_fraction <= 1.5:
            raise InputError(f"Pillar edge_fraction must be in (0, 1.5] (got {self.edge_fraction}).",
                             param=self.param_of("edge_fraction"))
        for side in ("left", "right"):
            pts = getattr(self, side)
            if pts is None and shape_yx is None and self.left is None and self.right is None:
                continue  # no points yet (CLI flags checked before the video is read)
            if pts is None:
                raise InputError(f"No {side} pillar point; place at least one point on each pillar top.",
                                 param="pillars")
            try:
                arr = np.asarray(pts, float).reshape(-1, 2) if len(pts) else np.zeros((0, 2))
            except (TypeError, ValueError) as exc:
                raise InputError(f"The {side} pillar points must be [y, x] pairs of numbers (px), got "
                                 f"{pts!r}.", param="pillars") from exc
            if arr.shape[0] == 0 or not np.all(np.isfinite(arr)):
                raise InputError(f"The {side} pillar needs at least one finite [y, x] point.", param="pillars")
            if shape_yx is not None:
                Y, X = shape_yx
                bad = (arr[:, 0] < 0) | (arr[:, 0] > Y - 1) | (arr[:, 1] < 0) | (arr[:, 1] > X - 1)
                if bad.any():
                    p = arr[bad][0]
                    raise InputError(f"The {side} pillar point [y={p[0]:.1f}, x={p[1]:.1f}] px lies outside "
                                     f"the {Y} x {X} px frame; place it on the pillar top.", param="pillars")
        for name in ("stiffness_uN_per_um", "stiffness_right_uN_per_um"):
            k = getattr(self, name)
            if k is not None and not (isinstance(k, (int, float)) and np.isfinite(k) and k > 0):
                raise InputError(f"Pillar stiffness must be a finite number > 0 µN/µm (got {k}).",
                                 param=self.param_of(name))
        return self

    def points(self) -> dict:
        return {"left": np.asarray(self.left, float).reshape(-1, 2), "right": np.asarray(self.right, float).reshape(-1, 2)}

    def stiffness(self) -> tuple[float, float] | None:
        """(k_left, k_right) µN/µm, from the given stiffness or the geometry; None if unknown."""
        if self.stiffness_uN_per_um is not None:
            kl = float(self.stiffness_uN_per_um)
            kr = float(self.stiffness_right_uN_per_um) if self.stiffness_right_uN_per_um is not None else kl
            return kl, kr
        if self.E_MPa is not None and self.height_um is not None:
            k = pillar_stiffness_from_geometry(self.E_MPa, self.height_um, self.force_location_um,
                                               self.diameter_um, self.width_um, self.thickness_um)
            kr = float(self.stiffness_right_uN_per_um) if self.stiffness_right_uN_per_um is not None else k
            return k, kr
        return None

    def resolved_method(self) -> str:
        return AUTO_METHOD if self.method == "auto" else self.method


#: a pillar-mask label must be at least this large (equivalent-disc radius, px) to be tracked
MIN_MASK_RADIUS_PX = 3.0


def pillar_points_from_mask(labels, radius_fraction: float = 0.85, shape_yx=None) -> tuple[dict, float]:
    """Pillar points from a label image (1 = left pillar, 2 = right pillar).

    Returns ``({"left": [[cy, cx]], "right": [[cy, cx]]}, radius_px)``: the label centroids and
    ``radius_fraction`` × the equivalent-disc radius sqrt(area/π) of the smaller label (a disc
    on the pillar top, inside its edge; see :class:`PillarParams`). ``shape_yx``: the frame
    size (Y, X) px the mask must have. Labels smaller than a disc of
    :data:`MIN_MASK_RADIUS_PX` are refused.
    """
    lab = np.asarray(labels)
    if lab.ndim == 3:
        lab = lab[0]
    if lab.ndim != 2:
        raise InputError(f"Pillar mask: expected a 2-D label image, got shape {lab.shape}.", param="pillars")
    if shape_yx is not None and tuple(lab.shape) != tuple(shape_yx):
        raise InputError(f"Pillar mask is {lab.shape[0]} x {lab.shape[1]} px but the frames are {shape_yx[0]} x "
                         f"{shape_yx[1]} px; draw the mask on a frame of this recording.", param="pillars")
    out, radii = {}, []
    for side, value in (("left", 1), ("right", 2)):
        m = lab == value
        if not m.any():
            raise InputError(f"Pillar mask has no pixel labelled {value} ({side} pillar); use 1 = left, 2 = right.",
                             param="pillars")
        r_eq = float(np.sqrt(m.sum() / np.pi))
        if r_eq < MIN_MASK_RADIUS_PX:
            raise InputError(f"Pillar mask: label {value} ({side} pillar) has only {int(m.sum())} px (a disc of radius "
                             f"{r_eq:.1f} px), too small to track; the label must cover the pillar top.",
                             param="pillars")
        cy, cx = ndi.center_of_mass(m)
        out[side] = [[float(cy), float(cx)]]
        radii.append(r_eq)
    return out, float(max(1.0, radius_fraction * min(radii)))


# -- local patch trackers ---------------------------------------------------------------------

def _crop(frames, t, box, sigma):
    img = read_frame(frames, t, box, dtype=np.float64)
    return ndi.gaussian_filter(img, sigma) if sigma > 0 else img


def track_patch_template(frames, center_yx, radius_px: float, reference: int, *, max_disp_px: float | None = None,
                         sigma_px: float = 0.7, max_iter: int = 40, tol_px: float = 1e-4,
                         order=None) -> np.ndarray:
    """Rigid sub-pixel displacement (T, 2) [dy, dx] px of a disc patch relative to the reference frame.

    Robust Gauss–Newton (Huber weights) on translation + brightness offset
    (:class:`~.registration.PatchRegistration`, ``model="translation"``) on cubic-spline
    interpolated crops smoothed with σ = ``sigma_px``; frames are visited outward from the
    reference with a warm start from the neighbouring frame. ``max_disp_px`` (default
    max(12 px, radius)) bounds the change from one frame to the next and sizes the crop.
    """
    from .registration import PatchRegistration

    T = n_frames(frames)
    shape = frame_shape(frames)
    if max_disp_px is None:
        max_disp_px = max(12.0, float(radius_px))
    box = crop_box(center_yx, radius_px, max_disp_px + 4, shape)
    origin = (box[0], box[2])
    reg = PatchRegistration(read_frame(frames, reference, box, dtype=np.float64), [center_yx], radius_px,
                            model="translation", origin=origin, smooth_px=sigma_px, min_pixels=9,
                            max_iter=max_iter, tol_px=tol_px, max_step_px=max_disp_px)
    if not reg.usable[0]:
        raise InputError(f"Pillar patch at {center_yx} has too few pixels inside the frame; move the point inwards.",
                         param="pillars")
    disp = np.zeros((T, 2))
    order = order or (list(range(reference + 1, T)) + list(range(reference - 1, -1, -1)))
    prev = {reference: np.zeros(2)}
    for t in order:
        d0 = prev.get(t - 1 if t > reference else t + 1, np.zeros(2))
        res = reg(read_frame(frames, t, box, dtype=np.float64), d0[None], origin=origin)
        d = res.params[0, :2]
        d = d if np.isfinite(d).all() else d0
        disp[t] = d
        prev[t] = d
    return disp


def track_patch_phase(frames, center_yx, radius_px: float, reference: int, *, upsample: int = 100,
                      sigma_px: float = 0.0) -> np.ndarray:
    """Displacement (T, 2) [dy, dx] px of the square patch around a point by upsampled phase
    correlation (Hann window) against the reference frame."""
    from skimage.registration import phase_cross_correlation

    T = n_frames(frames)
    box = crop_box(center_yx, radius_px, 0, frame_shape(frames))
    ref = _crop(frames, reference, box, sigma_px)
    win = np.outer(np.hanning(ref.shape[0]), np.hanning(ref.shape[1]))
    refw = (ref - ref.mean()) * win
    disp = np.zeros((T, 2))
    for t in range(T):
        if t == reference:
            continue
        cur = _crop(frames, t, box, sigma_px)
        shift, _, _ = phase_cross_correlation(refw, (cur - cur.mean()) * win, upsample_factor=int(upsample),
                                              normalization=None)
        disp[t] = -np.asarray(shift, float)
    return disp


# -- force ------------------------------------------------------------------------------------

FORCE_COLUMNS = (
    "frame", "time_s", "deflection_left_um", "deflection_right_um",
    "force_left_uN", "force_right_uN", "force_uN",
)


@dataclasses.dataclass
class ForceTrace:
    """Pillar deflection (µm, inward positive) and force (µN) per frame."""

    time_s: np.ndarray
    deflection_left_um: np.ndarray
    deflection_right_um: np.ndarray
    stiffness_left_uN_per_um: float | None = None
    stiffness_right_uN_per_um: float | None = None
    force_left_uN: np.ndarray | None = None
    force_right_uN: np.ndarray | None = None

    def __post_init__(self):
        self.time_s = np.asarray(self.time_s, float)
        self.deflection_left_um = np.asarray(self.deflection_left_um, float)
        self.deflection_right_um = np.asarray(self.deflection_right_um, float)
        if self.force_left_uN is None and self.stiffness_left_uN_per_um is not None:
            self.force_left_uN = self.stiffness_left_uN_per_um * self.deflection_left_um
        if self.force_right_uN is None and self.stiffness_right_uN_per_um is not None:
            self.force_right_uN = self.stiffness_right_uN_per_um * self.deflection_right_um
        if self.force_left_uN is not None:
            self.force_left_uN = np.asarray(self.force_left_uN, float)
        if self.force_right_uN is not None:
            self.force_right_uN = np.asarray(self.force_right_uN, float)

    @property
    def has_force(self) -> bool:
        return self.force_left_uN is not None and self.force_right_uN is not None

    @property
    def force_uN(self) -> np.ndarray | None:
        """Tissue force: mean of the two pillar forces (µN), or None without stiffness."""
        if not self.has_force:
            return None
        return 0.5 * (self.force_left_uN + self.force_right_uN)

    def to_csv(self, path) -> Path:
        n = self.time_s.size
        nan = np.full(n, np.nan)
        cols = [
            np.arange(n), self.time_s, self.deflection_left_um, self.deflection_right_um,
            self.force_left_uN if self.force_left_uN is not None else nan,
            self.force_right_uN if self.force_right_uN is not None else nan,
            self.force_uN if self.has_force else nan,
        ]
        buf = io.StringIO()
        buf.write(",".join(FORCE_COLUMNS) + "\n")
        np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt=["%d"] + ["%.6f"] * 6)
        return atomic_write_text(path, buf.getvalue().replace("nan", ""))

    @classmethod
    def from_csv(cls, path) -> "ForceTrace":
        path = Path(path)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "empty input file": reported below
                d = np.genfromtxt(path, delimiter=",", names=True, missing_values="", filling_values=np.nan)
        except (OSError, ValueError, IndexError, TypeError) as exc:
            raise InputError(f"{path}: cannot read force CSV ({exc}).") from exc
        names = d.dtype.names or ()
        missing = [c for c in FORCE_COLUMNS if c not in names]
        if missing:
            raise InputError(f"{path}: not a force CSV, missing column(s) {missing}.")
        d = np.atleast_1d(d)
        if d.size == 0:
            raise InputError(f"{path}: the force CSV has a header but no rows; run 'eht-vp track' again.")
        fl, fr = d["force_left_uN"], d["force_right_uN"]
        has = np.isfinite(fl).all() and np.isfinite(fr).all()
        return cls(
            time_s=d["time_s"], deflection_left_um=d["deflection_left_um"],
            deflection_right_um=d["deflection_right_um"],
            force_left_uN=fl if has else None, force_right_uN=fr if has else None,
        )



# -- pillar tracks -------------------------------------------------------------------------------

@dataclasses.dataclass
class PillarTracks:
    """Tracked pillar tops.

    rest_px : {"left": (M, 2), "right": (M, 2)} points at rest (px).
    displacement_px : (T, 2, 2) [[dy_L, dx_L], [dy_R, dx_R]] mean displacement of each pillar (px).
    axis_yx : unit vector left → right pillar at rest.
    fps, pixel_size_um, reference_frame, method.
    """

    rest_px: dict
    displacement_px: np.ndarray
    axis_yx: np.ndarray
    fps: float
    pixel_size_um: float
    reference_frame: int
    method: str
    radius_px: dict | None = None
    discs: dict | None = None
    rest: dict | None = None
    quality: np.ndarray | None = None  # (T, 2) match quality (template/phase), see match_quality

    @property
    def n_frames(self) -> int:
        return self.displacement_px.shape[0]

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.fps

    @property
    def centers_rest_px(self) -> np.ndarray:
        """(2, 2) mean rest position of the left and right pillar points."""
        return np.array([self.rest_px["left"].mean(0), self.rest_px["right"].mean(0)])

    @property
    def positions_px(self) -> np.ndarray:
        """(T, 2, 2) positions of the pillar centres (px)."""
        return self.centers_rest_px[None] + self.displacement_px

    @property
    def deflection_px(self) -> np.ndarray:
        """(T, 2) inward deflection (left, right) px: left +axis, right −axis."""
        return np.column_stack([self.displacement_px[:, 0] @ self.axis_yx, -(self.displacement_px[:, 1] @ self.axis_yx)])

    @property
    def deflection_um(self) -> np.ndarray:
        return self.deflection_px * self.pixel_size_um

    def force(self, stiffness: tuple[float, float] | float | None) -> ForceTrace:
        """:class:`ForceTrace` with F = k·δ (µN); deflection only when ``stiffness`` is None."""
        d = self.deflection_um
        kl = kr = None
        if stiffness is not None:
            kl, kr = (stiffness, stiffness) if np.isscalar(stiffness) else stiffness
        return ForceTrace(time_s=self.time_s, deflection_left_um=d[:, 0], deflection_right_um=d[:, 1],
                          stiffness_left_uN_per_um=kl, stiffness_right_uN_per_um=kr)

    def to_csv(self, path):
        """Write ``pillars.csv``: per frame the pillar-centre positions (px, µm), displacements
        and inward deflections of both pillars."""
        p = self.positions_px
        T = self.n_frames
        s = self.pixel_size_um
        dpx = self.deflection_px
        cols = {
            "frame": np.arange(T), "time_s": self.time_s,
            "left_y_px": p[:, 0, 0], "left_x_px": p[:, 0, 1], "right_y_px": p[:, 1, 0], "right_x_px": p[:, 1, 1],
            "left_y_um": p[:, 0, 0] * s, "left_x_um": p[:, 0, 1] * s,
            "right_y_um": p[:, 1, 0] * s, "right_x_um": p[:, 1, 1] * s,
            "left_dy_px": self.displacement_px[:, 0, 0], "left_dx_px": self.displacement_px[:, 0, 1],
            "right_dy_px": self.displacement_px[:, 1, 0], "right_dx_px": self.displacement_px[:, 1, 1],
            "deflection_left_px": dpx[:, 0], "deflection_right_px": dpx[:, 1],
            "deflection_left_um": dpx[:, 0] * s, "deflection_right_um": dpx[:, 1] * s,
        }
        buf = io.StringIO()
        buf.write(",".join(cols) + "\n")
        np.savetxt(buf, np.column_stack(list(cols.values())), delimiter=",", fmt=["%d"] + ["%.6f"] * (len(cols) - 1))
        return atomic_write_text(path, buf.getvalue())


@dataclasses.dataclass
class PillarDisc:
    """The disc tracked on one pillar top.

    centers_yx : (M, 2) disc centres (px; one per pillar top, several only when the points
        given for one pillar lie on different circles). radius_px : disc radius (px).
    edge_radius_px : radius of the top's edge (px). source : "fit" (top found from the given
        points, :func:`core.pillar_tops.fit_pillar_top`), "given" (points are the centres,
        ``radius_px`` given) or "click" (no edge found: the point is the centre, a warning).
    tops : the fitted tops (dicts, for the run data).
    """

    centers_yx: np.ndarray
    radius_px: float
    edge_radius_px: float
    source: str
    tops: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict:
        return {"centers_yx": np.asarray(self.centers_yx, float).tolist(), "radius_px": float(self.radius_px),
                "edge_radius_px": float(self.edge_radius_px), "source": self.source, "tops": self.tops}


def resolve_discs(image, params: PillarParams) -> dict:
    """The disc tracked on each pillar, {"left": PillarDisc, "right": PillarDisc}.

    With ``params.radius_px`` given (e.g. from a label mask) the points are the disc centres.
    Otherwise each point is a click anywhere on a pillar top: the top's circle is fitted to
    its edge in ``image`` (:func:`core.pillar_tops.fit_pillar_top`), points on the same top
    give one disc at the fitted centre ("track the whole top"), of radius
    ``params.edge_fraction`` × the edge radius. Where no edge is found the point itself is
    the centre with the old estimate (:func:`estimate_pillar_radius`) and a
    :class:`PillarEdgeWarning`.
    """
    from .pillar_tops import fit_pillar_top

    pts = params.points()
    if params.radius_px is not None:
        r = float(params.radius_px)
        return {side: PillarDisc(centers_yx=pts[side], radius_px=r, edge_radius_px=r, source="given")
                for side in ("left", "right")}
    img = np.asarray(image, np.float64)
    out = {}
    for side in ("left", "right"):
        tops, fallback = [], []
        for c in pts[side]:
            try:
                tops.append(fit_pillar_top(img, c, max_radius_px=params.max_radius_px))
            except InputError as exc:
                warnings.warn(f"{side} pillar: {exc} Using the point as the disc centre.", PillarEdgeWarning,
                              stacklevel=3)
                fallback.append(np.asarray(c, float))
        if tops:
            groups: list[list] = []
            for top in tops:  # points on the same top → one disc
                for g in groups:
                    if np.hypot(*(g[0].center_yx - top.center_yx)) < 0.5 * g[0].edge_radius_px:
                        g.append(top)
                        break
                else:
                    groups.append([top])
            centers = np.array([np.mean([t.center_yx for t in g], axis=0) for g in groups])
            edge = float(np.mean([t.edge_radius_px for t in tops]))
            out[side] = PillarDisc(centers_yx=centers, radius_px=max(3.0, params.edge_fraction * edge),
                                   edge_radius_px=edge, source="fit", tops=[t.to_dict() for t in tops])
        else:
            edge = float(np.mean([estimate_pillar_radius(img, c, params.max_radius_px) for c in fallback]))
            out[side] = PillarDisc(centers_yx=np.array(fallback), radius_px=max(3.0, params.edge_fraction * edge),
                                   edge_radius_px=edge, source="click")
    return out


def track_pillars(frames, params: PillarParams, *, reference: int, fps: float, pixel_size_um: float,
                  flow_tracks=None, flow_params=None, progress=None, discs: dict | None = None) -> PillarTracks:
    """Track both pillars (see the module docstring for the methods).

    ``discs``: the discs to track (:func:`resolve_discs`; default: resolved on the reference
    frame). ``flow_tracks`` (method "flow" only): (T, M, 2) positions of the pillar disc pixels
    tracked with the VPs' flow, ordered left discs then right discs as :func:`pillar_flow_points`
    returns them; computed here with :func:`core.tracking.track_points` if not given.
    ``progress(done, total)`` is called once per disc.
    """
    fps = require_positive(fps, param="fps", what="frame rate (frames/s)", needed_by="Pillar tracking")
    pixel_size_um = require_positive(pixel_size_um, param="pixel_size_um", what="pixel size (µm/px)",
                                     needed_by="Pillar deflection in µm")
    shape = frame_shape(frames)
    params.validate(shape)
    T = n_frames(frames)
    if not 0 <= int(reference) < T:
        raise InputError(f"Reference frame {reference} is outside the video (0..{T - 1}).", param="reference_frame")
    method = params.resolved_method()
    if discs is None:
        discs = resolve_discs(read_frame(frames, int(reference), dtype=np.float64), params)
    centers = {side: np.asarray(discs[side].centers_yx, float).reshape(-1, 2) for side in ("left", "right")}
    radius = {side: float(discs[side].radius_px) for side in ("left", "right")}
    axis = axis_from_points(centers["left"].mean(0), centers["right"].mean(0))
    disp = np.zeros((T, 2, 2))
    if method == "flow":
        fpts, owner = pillar_flow_points(params, radius, discs=discs)
        if flow_tracks is None:
            from .tracking import track_points

            flow_tracks = track_points(frames, fpts, flow_params, reference=reference, quality=False,
                                       refine=False).positions_px
        flow_tracks = np.asarray(flow_tracks, float)
        d = flow_tracks - fpts[None]
        for j in (0, 1):
            disp[:, j] = d[:, owner == j].mean(axis=1)
    else:
        jobs = [(j, side, c) for j, side in enumerate(("left", "right")) for c in centers[side]]
        track = track_patch_template if method == "template" else track_patch_phase
        done = [0]

        def one(job):
            out = track(frames, job[2], radius[job[1]], int(reference))
            done[0] += 1
            if progress is not None:
                progress(done[0], len(jobs))
            return out

        # the discs are independent (their solver releases the GIL): two at a time
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=min(2, len(jobs))) as pool:
            ds = list(pool.map(one, jobs))
        for j in (0, 1):
            disp[:, j] = np.mean([d for (jj, _s, _c), d in zip(jobs, ds) if jj == j], axis=0)
    quality = None if method == "flow" else match_quality(frames, centers, radius, disp, int(reference))
    return PillarTracks(rest_px=centers, displacement_px=disp, axis_yx=axis, fps=float(fps),
                        pixel_size_um=float(pixel_size_um), reference_frame=int(reference), method=method,
                        radius_px=radius, discs=discs, quality=quality)


#: a pillar whose median match quality is below this is reported as not trackable
PILLAR_MIN_QUALITY = 0.5


def match_quality(frames, centers: dict, radius: dict, disp, reference: int) -> np.ndarray:
    """(T, 2) match quality of the tracked pillar tops (left, right): the correlation
    coefficient between the reference frame's disc and frame t's disc moved by the tracked
    displacement (1 = the same picture; ~0 on noise, where the "displacement" means nothing)."""
    T = n_frames(frames)
    Y, X = frame_shape(frames)
    disp = np.asarray(disp, float)
    q = np.zeros((T, 2))
    for j, side in enumerate(("left", "right")):
        pts = np.vstack([disc_points(c, radius[side]) for c in centers[side]])
        # only the crop the disc visits is read (bilinear "nearest" sampling of a crop holding every
        # sample's neighbours, or meeting the frame border where the frame does, is the frame's)
        reach = np.vstack([pts.min(0) + np.minimum(disp[:, j].min(0), 0), pts.max(0) + np.maximum(disp[:, j].max(0), 0)])
        if not np.isfinite(reach).all():
            box, o = None, np.zeros(2)
        else:
            lo = np.clip(np.floor(reach[0]).astype(int) - 2, 0, [Y - 1, X - 1])
            hi = np.clip(np.ceil(reach[1]).astype(int) + 3, lo + 1, [Y, X])
            box, o = (lo[0], hi[0], lo[1], hi[1]), lo.astype(float)
        r0 = ndi.map_coordinates(read_frame(frames, int(reference), box, dtype=np.float64), (pts - o).T, order=1,
                                 mode="nearest")
        r0 = r0 - r0.mean()
        n0 = float(np.sqrt((r0 ** 2).sum())) + 1e-12
        for k in range(T):
            v = ndi.map_coordinates(read_frame(frames, k, box, dtype=np.float64), (pts + disp[k, j] - o).T, order=1,
                                    mode="nearest")
            v = v - v.mean()
            q[k, j] = float((r0 * v).sum() / (n0 * (float(np.sqrt((v ** 2).sum())) + 1e-12)))
    return q


def resolve_radius(frames, params: PillarParams, reference: int) -> dict:
    """Disc radius (px) per pillar (see :func:`resolve_discs`)."""
    discs = resolve_discs(read_frame(frames, int(reference), dtype=np.float64), params)
    return {side: float(d.radius_px) for side, d in discs.items()}


def pillar_flow_points(params: PillarParams, radius: dict, discs: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (M, 2) of all pillar discs and their owner (0 = left, 1 = right), for method "flow"
    (disc centres from ``discs`` when given, else the points of ``params``)."""
    pts = params.points() if discs is None else {s: np.asarray(d.centers_yx, float) for s, d in discs.items()}
    allp, owner = [], []
    for j, side in enumerate(("left", "right")):
        for c in pts[side]:
            dp = disc_points(c, radius[side])
            allp.append(dp)
            owner.append(np.full(len(dp), j))
    return np.concatenate(allp), np.concatenate(owner)


def force_trace(pillar_tracks: PillarTracks, params: PillarParams) -> ForceTrace:
    """ForceTrace of tracked pillars; warns (:class:`NoStiffnessWarning`) and returns
    deflections only when no stiffness or geometry is given."""
    k = params.stiffness()
    if k is None:
        warnings.warn(NoStiffnessWarning("No pillar stiffness given (stiffness_uN_per_um or the pillar geometry): "
                                         "reporting pillar deflections only, no force.",
                                         param="pillars.stiffness_uN_per_um"), stacklevel=2)
    return pillar_tracks.force(k)
