"""Parameters of the optical-flow stage.

One :class:`FlowParams` object (serialisable, see :class:`napari_eht_vp.core.params.Params`)
selects the backend and holds the per-backend settings :class:`TVL1Params`,
:class:`DISParams` and :class:`FarnebackParams`.

Mapping of the TV-L1 parameters to other implementations
--------------------------------------------------------
Our TV-L1 energy is (Zach, Pock, Bischof 2007; Sánchez Pérez, Meinhardt-Llopis, Facciolo,
IPOL 2013)::

    E(u) = ∫ |∇u_y| + |∇u_x|  +  λ · |I1(x + u(x)) − I0(x)|  dx

with both images linearly rescaled to the range 0–255 (``normalization="minmax"``).

* **OpenCV-contrib** ``cv2.optflow.DualTVL1OpticalFlow_create``: its ``lambda`` *is* our
  ``lambda_`` provided the images it sees are 0–255 (8-bit input is used as is, float input
  is multiplied by 255). ``tau``, ``theta``, ``epsilon`` map one to one; ``nscales`` =
  ``n_scales``; ``scaleStep`` = ``zoom_factor`` (OpenCV default 0.8); ``warps`` = ``n_warps``;
  ``innerIterations × outerIterations`` ≈ ``max_iterations`` (OpenCV default 30 × 10);
  ``medianFiltering=5`` ↔ ``median_filtering=True`` (5×5 after each warp). Its ``gamma`` is
  not implemented (0). To reproduce OpenCV on 8-bit video exactly pass the raw frames with
  ``normalization="none"`` (OpenCV does not stretch the intensities).
* **scikit-image** ``skimage.registration.optical_flow_tvl1(reference, moving,
  attachment=..., tightness=..., num_warp=..., num_iter=..., tol=..., prefilter=...)``
  converts the images with ``img_as_float`` (uint8/255, uint16/65535, floats unchanged) and
  minimises ``Σ |∇u| + attachment·|ρ|`` with ρ in those units (its thresholding step uses
  attachment·tightness where ours uses λθ). Scaling both images by s scales ρ and ∇I by s,
  which leaves the minimiser unchanged iff the data weight is divided by s. Hence, for
  images spanning a range R in scikit-image's units (R = 1 for images stretched to 0–1)::

      attachment = λ · 255 / R          tightness = θ   (its dt = 0.25 is our τ in 2-D)

  The study's λ = 0.1 is ``attachment ≈ 25.5`` on 0–1 images (scikit-image's default 15 is
  λ ≈ 0.059). Passing ``attachment=0.1`` is **wrong**: 255× too little data weight (checked by
  ``tests/core/flow/test_flow_skimage_mapping.py``; figures in ``docs/optical_flow.md``).
  scikit-image also uses a 0.5 scale step down to ~16 px,
  bilinear warps, a fixed iteration count and no median filter.

See ``docs/optical_flow.md`` for the derivation, the algorithm and measured accuracy.
"""

from __future__ import annotations

import dataclasses
import math

from ..errors import InputError
from ..params import Params, ui

#: backends accepted by :class:`FlowParams.method`
METHODS = ("tvl1", "dis", "farneback")
#: streaming modes accepted by :class:`FlowParams.mode`
MODES = ("reference", "frame_to_frame")
#: automatic downsampling (FlowParams.downsample = None) keeps a flow that only initialises the
#: particle registration at most this many px
AUTO_FLOW_PIXELS = 25_000
#: DIS presets by name (OpenCV's ``DISOPTICAL_FLOW_PRESET_*``)
DIS_PRESETS = ("ultrafast", "fast", "medium")


def _positive(cls: str, name: str, value, *, allow_zero: bool = False, integer: bool = False, param=None):
    """Refuse ``value`` unless it is a finite number > 0 (``allow_zero``: >= 0; ``integer``: whole);
    the error's ``param`` is ``param`` or the field's (``cls`` is the class name)."""
    ok_type = isinstance(value, (int, float)) and not isinstance(value, bool)
    if integer:
        ok_type = ok_type and float(value).is_integer()
    if not ok_type or not math.isfinite(float(value)) or (value < 0 if allow_zero else value <= 0):
        what = "a non-negative" if allow_zero else "a positive"
        kind = "integer" if integer else "number"
        raise InputError(f"{cls}.{name} must be {what} {kind}, got {value!r}. Fix the flow parameters.",
                         param=param or globals()[cls].param_of(name))  # the class of that name below


@dataclasses.dataclass
class TVL1Params(Params):
    """Dense TV-L1 optical flow (Zach–Pock–Bischof duality; IPOL 2013 variant).

    Attributes
    ----------
    tau : float
        Time step of the dual (projection) update; must be ≤ 0.25 for convergence.
    lambda_ : float
        Data-term weight λ for images scaled to 0–255 (serialised as ``"lambda"``). Larger =
        less smoothing, more noise. The source study used λ = 0.1. Same meaning as OpenCV's
        ``lambda``; scikit-image's ``attachment`` = λ·255 (see the module docstring).
    theta : float
        Coupling weight between the two sub-problems (small = tight coupling).
    n_scales : int
        Number of pyramid levels (the study: 5, OpenCV default). With ``zoom_factor=0.8``
        five levels reach 0.8⁴ ≈ 0.41 of the full resolution, so a cold start recovers
        displacements of ~5 px on fine texture; :func:`iter_flows` follows larger ones through
        warm starts. Levels smaller than 16 px are dropped.
    zoom_factor : float
        Scale step between pyramid levels, in (0, 1) (OpenCV ``scaleStep`` 0.8; IPOL and
        scikit-image use 0.5).
    n_warps : int
        Warps (re-linearisations of I1 around the current flow) per scale.
    epsilon : float
        Stopping threshold (px): the inner loop of a warp stops when the mean squared update
        of the flow is below ``epsilon²``.
    max_iterations : int
        Maximum inner iterations per warp (IPOL: 300).
    median_filtering : bool
        5×5 median filter of the flow after each warp (as OpenCV does); removes outliers.
    presmooth_sigma : float
        Gaussian σ (px) applied to both images at the finest scale before building the pyramid.
        Default 0 (off): smoothing does not commute with a non-rigid warp, so it adds error on
        contracting tissue; IPOL uses 0.8 (which helps only with strong noise; measured in
        docs/optical_flow.md, benchmarks/bench_presmooth.py). The coarser levels are always
        smoothed with σ = 0.6·sqrt(1/zoom² − 1) before each downsampling (IPOL).
    normalization : str
        ``"minmax"``: rescale both images linearly to 0–255 with their joint min/max (or the
        reference frame's range in :func:`iter_flows`), as IPOL does; ``"none"``: use the
        intensities as given (reproduces OpenCV on raw 8-bit frames).
    warm_n_scales : int
        Pyramid levels used when an initial flow (warm start) is given: only the finest
        ``warm_n_scales`` levels are solved (1 = full resolution only).
    warm_n_warps : int
        Warps per scale used with a warm start.

    Notes
    -----
    Reproduce the study ("TV-L1, λ = 0.1, 5 scales", OpenCV parametrisation) with the
    defaults. OpenCV-contrib: ``DualTVL1OpticalFlow_create(tau=0.25, lambda_=0.1, theta=0.3,
    nscales=5, warps=5, epsilon=0.01, scaleStep=0.8, medianFiltering=5)`` on 0–255 images.
    scikit-image: ``optical_flow_tvl1(I0/255, I1/255, attachment=25.5, tightness=0.3)`` on
    images stretched to 0–255 first (``attachment = 255·λ``; not 0.1).
    """

    param_prefix = "flow.tvl1"

    tau: float = 0.25
    lambda_: float = 0.1
    theta: float = 0.3
    n_scales: int = 5
    zoom_factor: float = 0.8
    n_warps: int = 5
    epsilon: float = 0.01
    max_iterations: int = 300
    median_filtering: bool = True
    presmooth_sigma: float = 0.0
    normalization: str = "minmax"
    warm_n_scales: int = 3
    warm_n_warps: int = 5

    def __post_init__(self):
        self.validate()

    def validate(self) -> "TVL1Params":
        c = "TVL1Params"
        _positive(c, "tau", self.tau)
        if self.tau > 0.25:
            raise InputError(f"{c}.tau must be ≤ 0.25 (the dual step diverges above), got {self.tau}.",
                             param=self.param_of("tau"))
        _positive(c, "lambda_", self.lambda_)
        _positive(c, "theta", self.theta)
        for name in ("n_scales", "n_warps", "max_iterations", "warm_n_scales", "warm_n_warps"):
            _positive(c, name, getattr(self, name), integer=True)
            setattr(self, name, int(getattr(self, name)))
        _positive(c, "epsilon", self.epsilon)
        _positive(c, "presmooth_sigma", self.presmooth_sigma, allow_zero=True)
        if not (isinstance(self.zoom_factor, (int, float)) and 0.0 < self.zoom_factor < 1.0):
            raise InputError(f"{c}.zoom_factor (scale step) must be in (0, 1), got {self.zoom_factor!r}; "
                             "OpenCV uses 0.8, IPOL 0.5.", param=self.param_of("zoom_factor"))
        if self.normalization not in ("minmax", "none"):
            raise InputError(f"{c}.normalization must be 'minmax' or 'none', got {self.normalization!r}.",
                             param=self.param_of("normalization"))
        self.median_filtering = bool(self.median_filtering)
        return self

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["lambda"] = d.pop("lambda_")
        return d

    @classmethod
    def from_dict(cls, data):
        if isinstance(data, dict) and "lambda" in data:
            data = dict(data)
            if "lambda_" in data:
                raise InputError("TVL1Params: give either 'lambda' or 'lambda_', not both.",
                                 param=cls.param_of("lambda_"))
            data["lambda_"] = data.pop("lambda")
        return super().from_dict(data)


@dataclasses.dataclass
class DISParams(Params):
    """OpenCV's Dense Inverse Search flow (``cv2.DISOpticalFlow``), on 8-bit images.

    Attributes
    ----------
    preset : str
        ``"ultrafast"``, ``"fast"`` or ``"medium"``: the OpenCV preset the object is created
        with; the fields below that are not None override it.
    finest_scale : int | None
        Finest pyramid level computed (0 = full resolution; OpenCV presets use 1–2, which
        leaves the last level to upsampling — use 0 for sub-pixel accuracy).
    patch_size, patch_stride : int | None
        Patch size and stride (px).
    gradient_descent_iterations : int | None
        Gradient-descent iterations per patch.
    variational_refinement_iterations : int | None
        Iterations of the variational refinement (0 disables it).
    variational_refinement_alpha, variational_refinement_delta, variational_refinement_gamma
        Smoothness, colour-constancy and gradient-constancy weights of the refinement.
    use_mean_normalization, use_spatial_propagation : bool | None
        OpenCV switches.
    """

    param_prefix = "flow.dis"

    preset: str = "medium"
    finest_scale: int | None = 0
    patch_size: int | None = None
    patch_stride: int | None = None
    gradient_descent_iterations: int | None = None
    variational_refinement_iterations: int | None = None
    variational_refinement_alpha: float | None = None
    variational_refinement_delta: float | None = None
    variational_refinement_gamma: float | None = None
    use_mean_normalization: bool | None = None
    use_spatial_propagation: bool | None = None

    def __post_init__(self):
        self.validate()

    def validate(self) -> "DISParams":
        if self.preset not in DIS_PRESETS:
            raise InputError(f"DISParams.preset must be one of {DIS_PRESETS}, got {self.preset!r}.",
                             param=self.param_of("preset"))
        for name in ("finest_scale", "variational_refinement_iterations"):
            v = getattr(self, name)
            if v is not None:
                _positive("DISParams", name, v, allow_zero=True, integer=True)
        for name in ("patch_size", "patch_stride", "gradient_descent_iterations"):
            v = getattr(self, name)
            if v is not None:
                _positive("DISParams", name, v, integer=True)
        for name in ("variational_refinement_alpha", "variational_refinement_delta",
                     "variational_refinement_gamma"):
            v = getattr(self, name)
            if v is not None:
                _positive("DISParams", name, v, allow_zero=True)
        return self


@dataclasses.dataclass
class FarnebackParams(Params):
    """``cv2.calcOpticalFlowFarneback`` settings (on 8-bit images).

    Attributes
    ----------
    pyr_scale : float
        Scale step between pyramid levels, in (0, 1).
    levels : int
        Number of pyramid levels (1 = no pyramid).
    winsize : int
        Averaging window (px); larger = smoother and more robust.
    iterations : int
        Iterations per level.
    poly_n : int
        Neighbourhood (px) of the polynomial expansion (5 or 7 typical).
    poly_sigma : float
        Gaussian σ (px) of the polynomial expansion (1.1 for poly_n 5, 1.5 for 7).
    gaussian_window : bool
        Gaussian instead of box averaging window (``OPTFLOW_FARNEBACK_GAUSSIAN``).
    """

    param_prefix = "flow.farneback"

    pyr_scale: float = 0.5
    levels: int = 4
    winsize: int = 21
    iterations: int = 5
    poly_n: int = 7
    poly_sigma: float = 1.5
    gaussian_window: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> "FarnebackParams":
        c = "FarnebackParams"
        if not (isinstance(self.pyr_scale, (int, float)) and 0.0 < self.pyr_scale < 1.0):
            raise InputError(f"{c}.pyr_scale must be in (0, 1), got {self.pyr_scale!r}.", param=self.param_of("pyr_scale"))
        for name in ("levels", "winsize", "iterations", "poly_n"):
            _positive(c, name, getattr(self, name), integer=True)
            setattr(self, name, int(getattr(self, name)))
        _positive(c, "poly_sigma", self.poly_sigma)
        return self


@dataclasses.dataclass
class FlowParams(Params):
    """Optical-flow stage: backend, streaming mode and reference frame.

    Attributes
    ----------
    method : str
        ``"tvl1"`` (default; numba TV-L1, the study's method), ``"dis"`` or ``"farneback"``.
    tvl1, dis, farneback
        Backend settings.
    mode : str
        ``"reference"`` (flow from the rest frame to every frame; no drift) or
        ``"frame_to_frame"`` (t−1 → t).
    reference_frame : int | None
        Index of the rest (reference) frame; None = automatic
        (:func:`choose_reference_frame`).
    roi_margin_px : int
        Margin (px) added around the ROI bounding box; flow is computed only there.
    downsample : int | None
        Solve the flow on the frames block-averaged by this factor (``cv2.INTER_AREA``) and
        interpolate it back to full resolution (bilinear, values scaled): the cost of the flow
        falls by about factor². 1 = full resolution. None (default) = automatic: full resolution
        wherever the flow is itself the result; where it only initialises the per-particle
        registration (reference-mode tracking with every point refined, see
        :mod:`napari_eht_vp.core.tracking`), the smallest factor that brings the flow grid to at
        most :data:`AUTO_FLOW_PIXELS` px — the particles are then measured at full resolution by
        the registration, whose result does not depend on its starting point (measured in
        docs/performance.md).
    """

    param_prefix = "flow"

    method: str = ui("tvl1", label="flow method", choices=METHODS,
                     help="tvl1: the most accurate (TV-L1, the study's method); dis and farneback: faster, "
                          "for a quick look.")
    tvl1: TVL1Params = ui(label="TV-L1 solver", advanced=True, default_factory=TVL1Params,
                          help="Settings of the TV-L1 solver; the defaults reproduce the study.")
    dis: DISParams = ui(label="DIS solver", advanced=True, default_factory=DISParams,
                        help="Settings of OpenCV's DIS flow.")
    farneback: FarnebackParams = ui(label="Farnebäck solver", advanced=True, default_factory=FarnebackParams,
                                    help="Settings of OpenCV's Farnebäck flow.")
    mode: str = ui("reference", label="flow from", choices=MODES, advanced=True,
                   help="reference: from the rest frame to every frame (no drift; default); frame_to_frame: "
                        "from each frame to the next (for large motion, accumulates drift).")
    reference_frame: int | None = ui(None, label="rest frame", min=0, max=10_000_000, none="automatic",
                                     advanced=True, help="The frame where the tissue is relaxed; positions are "
                                                         "measured from it. Automatic: the quietest frame.")
    roi_margin_px: int = ui(16, label="margin around the ROI", unit="px", min=0, max=10_000, advanced=True,
                            help="The flow is computed on the ROI plus this margin only. Increase it when the "
                                 "tissue moves out of the ROI.")
    downsample: int | None = ui(None, label="flow grid coarsening", min=1, max=64, none="automatic",
                                advanced=True, help="Solve the flow on frames block-averaged by this factor. "
                                                    "Automatic: full resolution where the flow is the result; "
                                                    "coarser where it only starts the particle registration.")

    def __post_init__(self):
        self.validate()

    def validate(self) -> "FlowParams":
        if self.method not in METHODS:
            raise InputError(f"FlowParams.method must be one of {METHODS}, got {self.method!r}.",
                             param=self.param_of("method"))
        if self.mode not in MODES:
            raise InputError(f"FlowParams.mode must be one of {MODES}, got {self.mode!r}.", param=self.param_of("mode"))
        for name, cls in (("tvl1", TVL1Params), ("dis", DISParams), ("farneback", FarnebackParams)):
            v = getattr(self, name)
            if isinstance(v, dict):
                v = cls.from_dict(v)
                setattr(self, name, v)
            if not isinstance(v, cls):
                raise InputError(f"FlowParams.{name} must be a {cls.__name__}, got {type(v).__name__}.",
                                 param=self.param_of(name))
        if self.reference_frame is not None:
            _positive("FlowParams", "reference_frame", self.reference_frame, allow_zero=True, integer=True,
                      param="reference_frame")
            self.reference_frame = int(self.reference_frame)
        _positive("FlowParams", "roi_margin_px", self.roi_margin_px, allow_zero=True, integer=True)
        self.roi_margin_px = int(self.roi_margin_px)
        if self.downsample is not None:
            _positive("FlowParams", "downsample", self.downsample, integer=True)
            self.downsample = int(self.downsample)
        return self

    def resolved_downsample(self, shape_hw, initialises: bool = False) -> int:
        """The factor used for a flow domain of ``shape_hw`` px (see ``downsample``);
        ``initialises``: the flow only starts a registration of every tracked point."""
        if self.downsample is not None:
            return int(self.downsample)
        if not initialises or self.mode != "reference":
            return 1
        n = float(shape_hw[0]) * float(shape_hw[1])
        return max(1, int(math.ceil(math.sqrt(n / AUTO_FLOW_PIXELS) - 1e-9)))

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["tvl1"] = self.tvl1.to_dict()
        return d
