"""``run_track``: the one tracking pipeline behind ``eht-vp track`` and the napari widget.

Stages (each a function below, passing one ``_TrackState``):

1. ``_inputs``: read the video (or take frames), physical metadata (fps, µm/px; explicit
   values override the file's; implausible values warned about), pillar points (given, from a
   label mask, or detected with ``auto_pillars``);
2. ``_frames``: bad frames (blank, flash, duplicated; :mod:`core.checks`) are flagged and
   hidden behind their nearest good neighbour;
3. ``_discs``: each pillar top's circle fitted from its points (:func:`core.pillars.resolve_discs`);
4. ``_geometry``: ROI (given, from the session, or suggested), tissue axis (pillar centre to
   pillar centre; the ROI's long axis without pillars), VP grid (or the session's particles);
5. ``_pillar_tracks``: a first reference frame (quiet motion, :func:`core.tracking.resolve_reference`),
   the pillar tops tracked against it;
6. ``_rest``: the rest state = the most relaxed state of the pillar deflection (:mod:`core.rest`),
   or the frame the user pinned; it becomes the reference of the optical flow;
7. ``_flow_tracks``: optical flow on the ROI bbox + margin and the VP tracks;
8. ``_pillar_force``: pillar displacement relative to the rest level, deflection, force;
   values of bad frames interpolated;
9. ``_background`` (static background drift), ``_beats`` (force / deflection and mean
   displacement, beats within noise dropped), ``_warnings`` (most VPs doubtful, …);
10. ``_summary`` and ``_write``: the run folder, written whole (``tracks.csv``, ``pillars.csv``,
    ``force.csv``, ``beats.csv``, ``summary.json``, ``session.json``, ``manifest.json``).

Progress and cancelling: ``progress(done, total)`` is called after every pillar and every flow
frame; raising any exception from it aborts the run (nothing is written).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from .beats import BeatParams, analyse_beats
from .checks import (DOUBTFUL_MAJORITY, MIN_BEAT_SNR, MOTION_FLOOR_PX, CleanFrames, FrameCheck, check_frames,
                     doubtful_warning, gate_beats, interpolate_bad, motion_summary, noise_sigma, plausible_metadata,
                     warn)
from .errors import InputError
from .flow import FlowParams
from .frames import read_frame
from .geometry import principal_axis as roi_axis
from .outdir import check_output_folder
from .particles import GridParams, ParticleGrid, check_grid, make_grid
from .pillars import (PILLAR_MIN_QUALITY, ForceTrace, PillarParams, PillarTracks, force_trace, pillar_flow_points,
                      pillar_points_from_mask, resolve_discs, track_pillars)
from .rest import relaxed_frames
from .roi import as_polygon, check_roi, expand_bbox, roi_bbox, roi_mask, suggest_roi
from .excel import write_summary_xlsx
from .rundir import RunData, make_summary, write_json, write_run
from .session import Session
from .threads import on_one_blas_thread
from .tracking import DOUBTFUL_QUALITY, FlowCache, resolve_reference, track_points
from .tracks import Tracks, axis_from_points

__all__ = ["run_track", "TrackResult", "roi_axis", "mean_displacement_um"]


@dataclasses.dataclass
class TrackResult:
    """Everything :func:`run_track` computed. ``run`` is the :class:`RunData` (what was written);
    ``path``, ``tracks`` and ``summary`` are also available directly, like on a RunData."""

    run: RunData
    grid: ParticleGrid
    pillars: PillarTracks | None
    force: ForceTrace | None
    beats: dict
    session: Session

    @property
    def path(self):
        return self.run.path

    @property
    def tracks(self) -> Tracks:
        return self.run.tracks

    @property
    def summary(self) -> dict:
        return self.run.summary


def mean_displacement_um(tracks: Tracks, min_quality: float = DOUBTFUL_QUALITY) -> np.ndarray:
    """(T,) mean displacement magnitude (µm) of the trustworthy particles (all if none is)."""
    d = np.hypot(*np.moveaxis(tracks.displacement_um, -1, 0))  # (T, N)
    good = tracks.quality >= min_quality
    if good.sum() == 0:
        good = np.ones_like(good)
    return d[:, good].mean(axis=1)


def _load_video(video, fps, pixel_size_um, channel=None, z=None, time_axis=None, position=None):
    from .video import Video, read_video

    if isinstance(video, (str, Path)):
        v = read_video(video, channel=channel, z=z, time_axis=time_axis, position=position)
    elif isinstance(video, Video):
        v = video
    else:
        arr = np.asarray(video)
        if arr.ndim != 3:
            raise InputError(f"Expected a (T, Y, X) frame stack, got shape {arr.shape}.", param="video")
        v = Video.from_array(arr)
    if fps is not None or pixel_size_um is not None:
        v = v.with_metadata(fps=fps, pixel_size_um=pixel_size_um)
    return v


def _reference_info_summary(info: dict) -> dict:
    keep = ("method", "reference_frame", "interval", "starts_at_rest", "threshold", "active")
    return {k: info[k] for k in keep if k in info}


#: the refinement patches of the end columns stop this far (px) beyond the outermost VPs
REFINE_AXIAL_MARGIN_PX = 2.0


def _refine_mask(roi_poly, shape, vp, axis, margin_px: float = REFINE_AXIAL_MARGIN_PX) -> np.ndarray:
    """Pixels the VP refinement may use: inside the ROI *and* within the axial extent of the VP
    grid (± ``margin_px``).

    Beyond the outermost VP columns lies the tissue anchoring the strip to the pillars, where the
    strain changes abruptly; the end VPs are then measured from the grid side, like the field the
    model's nodes stand for (errors with and without the band: ``docs/tracking.md``).
    """
    m = roi_mask(roi_poly, shape)
    a = np.asarray(axis, float)
    s_vp = np.asarray(vp, float) @ a
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    s = yy * a[0] + xx * a[1]
    return m & (s >= s_vp.min() - margin_px) & (s <= s_vp.max() + margin_px)


@on_one_blas_thread  # idle BLAS threads would spin on the cores the kernels' threads use
def run_track(
    video=None,
    session: Session | str | Path | None = None,
    *,
    out_dir=None,
    roi=None,
    auto_roi: bool = False,
    pillars: PillarParams | dict | None = None,
    grid: GridParams | None = None,
    particles: ParticleGrid | None = None,
    fps: float | None = None,
    pixel_size_um: float | None = None,
    flow: FlowParams | None = None,
    beats: BeatParams | None = None,
    progress: Callable[[int, int], object] | None = None,
    cache: FlowCache | None = None,
    truth: dict | None = None,
    command: str = "track",
    measure_background: bool = True,
    figures: bool = True,
    pillar_mask=None,
    auto_pillars: bool = False,
) -> TrackResult:
    """Track a recording and (if ``out_dir`` is given) write its run folder.

    Parameters
    ----------
    video : path, :class:`core.video.Video` or (T, Y, X) array; default ``session.video``.
    session : :class:`Session` (or the path of a session file) with the inputs; explicit
        keyword arguments override its fields.
    out_dir : run folder to write (None: compute only).
    roi : (K, 2) polygon [y, x] px (or 2 rectangle corners).
    auto_roi : suggest the ROI from the video (:func:`core.roi.suggest_roi`) when none is given.
    pillars : :class:`PillarParams` or ``{"left": [[y, x], ...], "right": [...]}``; without
        pillar points only the tracks (and displacement beats) are produced.
    grid : :class:`GridParams`; particles : an edited :class:`ParticleGrid` (overrides the grid).
    fps, pixel_size_um : override the video metadata (frames/s, µm/px).
    flow : :class:`FlowParams`; beats : :class:`BeatParams`.
    progress : ``progress(done, total)``; raise from it to cancel.
    cache : a :class:`FlowCache` to keep the flows for :func:`core.tracking.retrack`.
    truth : ground-truth description stored in ``summary.json`` (synthetic runs).
    measure_background : also track patches of static background (outside the ROI and the
        pillars, :mod:`core.background`) and store their rigid motion in ``summary["background"]``
        — an independent drift measurement the closed loop checks ``rigid_drift`` against.
    figures : write the run figures (force.png, displacement.png, maps.png, quality.png;
        :mod:`core.figures`) beside the CSVs.
    pillar_mask : a (Y, X) label image of the pillar tops (1 = left, 2 = right; its size must
        be the frames'): its centroids and size give the discs.
    auto_pillars : find both pillar tops automatically (:func:`core.pillar_tops.detect_pillar_tops`,
        near the ends of ``roi`` when given).

    Returns
    -------
    :class:`TrackResult` (``.run`` is the :class:`RunData`).

    Raises
    ------
    MetadataError : fps or pixel size unknown (``param`` "fps" / "pixel_size_um").
    InputError : no ROI, bad ROI/grid/pillar points, ...
    """
    if out_dir is not None:
        check_output_folder(out_dir)  # before the computation, not after it
    st = _inputs(video, session, pillars=pillars, grid=grid, fps=fps, pixel_size_um=pixel_size_um, flow=flow,
                 beats=beats, pillar_mask=pillar_mask, auto_pillars=auto_pillars, roi=roi)
    _frames(st)
    _discs(st)
    _geometry(st, roi=roi, auto_roi=auto_roi, particles=particles)
    _pillar_tracks(st, progress=progress)
    _rest(st)
    # the background drift is independent of the VP tracking: measured at the same time
    background = _Concurrent(_background, st) if measure_background else None
    try:
        _flow_tracks(st, progress=progress, cache=cache)
    finally:
        if background is not None:
            background.result()
    _pillar_force(st)
    _beats(st)
    _warnings(st)
    summary = _summary(st, command, truth)
    path = _write(st, out_dir, summary, figures=figures) if out_dir is not None else None
    run = RunData(path=Path(path) if path is not None else None, tracks=st.tracks, force=st.force, summary=summary)
    return TrackResult(run=run, grid=st.particles, pillars=st.ptracks, force=st.force, beats=st.beat_results,
                       session=st.s)


# -- stages of run_track -----------------------------------------------------------------------

@dataclasses.dataclass
class _TrackState:
    """What the stages of :func:`run_track` hand on to each other (filled stage by stage)."""

    s: Session                      # the session, explicit arguments applied
    video_arg: object               # what the caller passed as ``video`` (path, Video or array)
    v: object                       # the :class:`core.video.Video`
    fps: float                      # frames/s
    px: float                       # µm/px
    frames: object = None           # (T, Y, X) frames seen by the trackers (bad frames hidden)
    check: FrameCheck | None = None
    pillar_pts: dict | None = None  # {"left": (M, 2), "right": (M, 2)} px: the given points
    discs: dict | None = None       # {"left": PillarDisc, "right": PillarDisc}
    detected: dict | None = None    # pillar tops found by auto_pillars
    roi_poly: np.ndarray | None = None
    axis: np.ndarray | None = None
    particles: ParticleGrid | None = None
    ref0: int = 0                   # first reference (quiet motion): what the pillars are tracked against
    ref: int = 0                    # rest frame = reference of the optical flow
    rinfo: dict = dataclasses.field(default_factory=dict)
    rest: dict | None = None        # rest state of the pillars (core.rest)
    bbox: tuple | None = None
    flow_result: object = None      # core.tracking track_points result (VPs + pillar-disc pixels)
    tracks: Tracks | None = None
    ptracks: PillarTracks | None = None
    force: ForceTrace | None = None
    background: dict | None = None
    beat_results: dict = dataclasses.field(default_factory=dict)
    tissue: dict | None = None       # width, cross-section, pillar distance (core.beats.analyse_beats)
    motion: dict = dataclasses.field(default_factory=dict)
    warnings: list = dataclasses.field(default_factory=list)

    @property
    def shape(self) -> tuple:
        return tuple(int(n) for n in self.v.shape[1:3])

    @property
    def have_pillars(self) -> bool:
        return self.pillar_pts is not None

    @property
    def n_vp(self) -> int:
        return int(self.particles.positions_px.shape[0])

    @property
    def pinned(self) -> bool:
        return self.s.flow.reference_frame is not None


def _inputs(video, session, *, pillars, grid, fps, pixel_size_um, flow, beats, pillar_mask, auto_pillars,
            roi) -> _TrackState:
    """Session + explicit arguments → video with fps and µm/px, validated pillar points."""
    if isinstance(session, (str, Path)):
        session = Session.load(session)
    s = dataclasses.replace(session) if session is not None else Session()
    # explicit arguments override the session
    if video is None:
        video = s.video
    if video is None:
        raise InputError("No video given; pass video (a path, Video or array) or a session with a video path.",
                         param="video")
    if fps is not None:
        s.fps = float(fps)
    if pixel_size_um is not None:
        s.pixel_size_um = float(pixel_size_um)
    if grid is not None:
        s.grid = grid
    if flow is not None:
        s.flow = flow
    if beats is not None:
        s.beats = beats
    if isinstance(pillars, dict):
        base = s.pillars if s.pillars is not None else PillarParams()
        pillars = base.replace(left=pillars.get("left"), right=pillars.get("right"))
    if pillars is not None:
        s.pillars = pillars
    v = _load_video(video, s.fps, s.pixel_size_um, s.channel, s.z, s.time_axis, s.position)
    fps_ = v.require_fps()
    px = v.require_pixel_size()
    s.fps, s.pixel_size_um = float(fps_), float(px)
    if isinstance(video, (str, Path)):
        s.video = str(Path(video).expanduser().resolve())
    if v.n_frames < 2:
        raise InputError(f"The recording has {v.n_frames} frame(s); tracking needs at least 2.", param="video")
    st = _TrackState(s=s, video_arg=video, v=v, fps=float(fps_), px=float(px), frames=v.data)
    for msg in plausible_metadata(st.fps, st.px):
        warn(msg, st.warnings)
    if pillar_mask is not None:
        pts, radius = pillar_points_from_mask(pillar_mask, shape_yx=st.shape)
        s.pillars = (s.pillars or PillarParams()).replace(left=pts["left"], right=pts["right"], radius_px=radius)
    if auto_pillars:
        from .pillar_tops import detect_pillar_tops

        img = read_frame(v.data, 0, dtype=np.float64)
        left, right = detect_pillar_tops(img, roi=roi if roi is not None else s.roi,
                                         max_radius_px=s.pillars.max_radius_px if s.pillars else None)
        st.detected = {"left": left.to_dict(), "right": right.to_dict()}
        s.pillars = (s.pillars or PillarParams()).replace(left=[left.center_yx.tolist()],
                                                          right=[right.center_yx.tolist()])
    if s.pillars is not None and s.pillars.left is not None and s.pillars.right is not None:
        s.pillars.validate(st.shape)
        st.pillar_pts = s.pillars.points()
    return st


def _frames(st: _TrackState) -> None:
    """Blank / flash / duplicated frames: flagged, hidden behind their nearest good neighbour."""
    st.check = check_frames(st.v.data)
    if st.check.n_bad:
        st.frames = CleanFrames(st.v.data, st.check)
        warn(st.check.message(), st.warnings)
        r = st.s.flow.reference_frame
        if r is not None and 0 <= int(r) < st.v.n_frames and st.check.bad[int(r)]:
            raise InputError(f"The pinned rest frame {r} is a bad frame ({st.check.reasons[int(r)]}); pin another "
                             "one.", param="reference_frame")


def _discs(st: _TrackState) -> None:
    """The disc tracked on each pillar top (fitted from the given points on a good frame)."""
    if st.have_pillars:
        st.discs = resolve_discs(read_frame(st.frames, int(st.check.good[0]), dtype=None), st.s.pillars)


def _geometry(st: _TrackState, *, roi, auto_roi, particles) -> None:
    """ROI polygon, tissue axis and the VP grid (or the session's edited particles)."""
    s, shape = st.s, st.shape
    if roi is not None:
        s.roi = as_polygon(roi).tolist()
    centres = ({side: np.asarray(d.centers_yx, float) for side, d in st.discs.items()} if st.discs else None)
    if s.roi is None and particles is None and s.particles is None:
        if not auto_roi:
            raise InputError("No ROI: give roi (a polygon), auto_roi=True, or a session with an ROI.", param="roi")
        s.roi = suggest_roi(st.frames, pillars=centres).tolist()
    st.roi_poly = check_roi(s.roi, shape) if s.roi is not None else None

    if centres is not None:
        st.axis = axis_from_points(centres["left"].mean(0), centres["right"].mean(0))
    elif st.roi_poly is not None:
        st.axis = roi_axis(st.roi_poly)
    else:
        st.axis = np.array([0.0, 1.0])

    if particles is None and s.particles is not None:
        particles = dataclasses.replace(s.particles, axis_yx=st.axis, params=s.grid)
    if particles is None:
        particles = make_grid(st.roi_poly, st.axis, s.grid, pixel_size_um=st.px, shape_yx=shape)
    else:  # edited or loaded: the model turns collapsed columns into transverse contractile elements
        check_grid(particles, "The edited VP grid")
    s.set_particles(particles)
    vp = particles.positions_px
    bad = (vp[:, 0] < 0) | (vp[:, 0] > shape[0] - 1) | (vp[:, 1] < 0) | (vp[:, 1] > shape[1] - 1)
    if bad.any():
        raise InputError(f"{int(bad.sum())} virtual particle(s) lie outside the {shape[0]} x {shape[1]} px frame.",
                         param="particles")
    st.particles = particles
    region = st.roi_poly if st.roi_poly is not None else vp
    st.bbox = roi_bbox(np.vstack([np.asarray(region).reshape(-1, 2), vp]), shape, margin_px=s.flow.roi_margin_px)


def _n_pillar_steps(st: _TrackState) -> int:
    if st.have_pillars and st.s.pillars.resolved_method() != "flow":
        return sum(len(d.centers_yx) for d in st.discs.values())
    return 0


def _pillar_tracks(st: _TrackState, *, progress) -> None:
    """First reference frame (quiet motion, or the pinned one; never a bad frame) and the
    pillar tops tracked against it (template / phase; the "flow" method waits for the flow)."""
    ref0, st.rinfo = resolve_reference(st.frames, st.s.flow, st.bbox)
    st.ref0 = st.ref = st.check.nearest_good(ref0)
    if not st.have_pillars or st.s.pillars.resolved_method() == "flow":
        return
    total = _n_pillar_steps(st) + st.v.n_frames

    def pillar_progress(done, _tot):
        if progress is not None:
            progress(done, total)

    st.ptracks = track_pillars(st.frames, st.s.pillars, reference=st.ref0, fps=st.fps, pixel_size_um=st.px,
                               discs=st.discs,
                               progress=pillar_progress)


def _contraction_px(pt: PillarTracks) -> np.ndarray:
    """(T,) mean inward deflection of both pillars (px) relative to the tracking reference."""
    return pt.deflection_px.mean(axis=1)


def _rest(st: _TrackState) -> None:
    """The rest state: the most relaxed state of the pillar deflection (core.rest), or the
    pinned frame; it becomes the reference frame of the optical flow."""
    if st.ptracks is None:
        return
    c = _contraction_px(st.ptracks)
    if st.pinned:
        R, rest, info = np.array([st.ref0]), st.ref0, {"noise_px": None}
        method = "pinned (reference_frame)"
    else:
        R, rest, info = relaxed_frames(c, good=~st.check.bad)
        method = "most relaxed (pillar deflection)"
    st.ref = int(rest)
    st.rest = {"method": method, "reference_frame": int(rest), "relaxed_frames": [int(i) for i in R],
               "tracking_reference_frame": int(st.ref0), "noise_px": info["noise_px"],
               "contraction_at_tracking_reference_px": float(c[st.ref0] - c[R].mean())}


def _flow_tracks(st: _TrackState, *, progress, cache) -> None:
    """Optical flow against the rest frame and the VP tracks (plus the pillar-disc pixels when
    the pillars are tracked with the flow)."""
    s, shape, frames = st.s, st.shape, st.frames
    fp = s.flow
    vp = st.particles.positions_px
    bbox = st.bbox
    extra = None
    if st.have_pillars and s.pillars.resolved_method() == "flow":
        radius = {side: d.radius_px for side, d in st.discs.items()}
        extra, _owner = pillar_flow_points(s.pillars, radius, discs=st.discs)
        bbox = roi_bbox(np.vstack([np.array([[bbox[0], bbox[2]], [bbox[1] - 1, bbox[3] - 1]]), extra]), shape,
                        margin_px=0)
        bbox = expand_bbox(bbox, fp.roi_margin_px // 2, shape)
    offset = _n_pillar_steps(st)
    total = offset + st.v.n_frames

    def flow_progress(done, _tot):
        if progress is not None:
            progress(offset + done, total)

    all_pts = vp if extra is None else np.vstack([vp, extra])
    mask = _refine_mask(st.roi_poly, shape, vp, st.axis) if st.roi_poly is not None else None
    refine_sel = np.arange(all_pts.shape[0]) < vp.shape[0]  # refine the VPs, not the pillar-disc pixels
    res = track_points(frames, all_pts, fp, bbox=bbox, reference=st.ref, progress=flow_progress, cache=cache, mask=mask,
                       refine=refine_sel)
    n_vp = st.n_vp
    p = st.particles
    st.flow_result = res
    pos = res.positions_px[:, :n_vp]
    if st.check.n_bad:
        pos = interpolate_bad(pos, st.check.bad)
    st.tracks = Tracks(positions_px=pos, track_id=p.track_id, row=p.row, col=p.col,
                       fps=st.fps, pixel_size_um=st.px, axis_yx=st.axis, reference_frame=st.ref,
                       quality=res.quality[:n_vp])


def _pillar_force(st: _TrackState) -> None:
    """Pillar displacement relative to the rest level (bad frames interpolated), deflection, force."""
    if not st.have_pillars:
        return
    res = st.flow_result
    if st.ptracks is None:  # method "flow": the pillar-disc pixels went with the flow
        st.ptracks = track_pillars(st.frames, st.s.pillars, reference=st.ref, fps=st.fps, pixel_size_um=st.px,
                                   discs=st.discs,
                                   flow_tracks=res.positions_px[:, st.n_vp:], flow_params=st.s.flow)
        if not st.pinned:
            c = _contraction_px(st.ptracks)
            R, rest, info = relaxed_frames(c, good=~st.check.bad)
            st.rest = {"method": "most relaxed (pillar deflection; the flow reference is not moved with "
                       "method 'flow')", "reference_frame": int(st.ref), "relaxed_frames": [int(i) for i in R],
                       "tracking_reference_frame": int(st.ref), "noise_px": info["noise_px"],
                       "contraction_at_tracking_reference_px": float(c[st.ref] - c[R].mean())}
        else:
            st.rest = {"method": "pinned (reference_frame)", "reference_frame": int(st.ref),
                       "relaxed_frames": [int(st.ref)], "tracking_reference_frame": int(st.ref), "noise_px": None,
                       "contraction_at_tracking_reference_px": 0.0}
    pt = st.ptracks
    disp = interpolate_bad(pt.displacement_px, st.check.bad) if st.check.n_bad else np.array(pt.displacement_px)
    R = np.asarray(st.rest["relaxed_frames"], int)
    level = disp[R].mean(axis=0)  # (2, 2): sub-frame rest level of each pillar
    st.rest["level_px"] = {"left": level[0].tolist(), "right": level[1].tolist()}
    pt.displacement_px = disp - level[None]
    pt.rest_px = {side: np.asarray(pt.rest_px[side], float) + level[j] for j, side in enumerate(("left", "right"))}
    pt.reference_frame = int(st.ref)
    pt.rest = st.rest
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        st.force = force_trace(pt, st.s.pillars)
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)


class _Concurrent:
    """``fn(*args)`` in a thread (its compiled kernels release the GIL: another core works on
    it); ``result()`` waits and re-raises what it raised."""

    def __init__(self, fn, *args):
        import threading

        self._exc = None

        def work():
            try:
                fn(*args)
            except BaseException as exc:  # re-raised by result()
                self._exc = exc

        self._thread = threading.Thread(target=work, name=f"eht-vp-{fn.__name__.strip('_')}", daemon=True)
        self._thread.start()

    def result(self) -> None:
        self._thread.join()
        if self._exc is not None:
            raise self._exc


def _background(st: _TrackState) -> None:
    """Rigid motion of the static background (an independent drift measurement)."""
    from .background import background_mask, measure_background_motion

    edge = ({side: d.edge_radius_px for side, d in st.discs.items()} if st.discs else None)
    centres = (np.vstack([np.asarray(d.centers_yx, float) for d in st.discs.values()]) if st.discs else None)
    bmask = background_mask(st.shape, st.roi_poly, centres, max(edge.values()) if edge else None)
    bg = measure_background_motion(st.frames, st.ref, bmask)
    st.background = bg.to_dict(st.fps, st.px) if bg is not None else {"n_points": 0,
                                                                       "note": "no background patch found"}


def _untrackable(st: _TrackState) -> dict:
    """{signal: reason} for signals whose source could not be tracked: pillars with a low
    match quality (force / deflection), a majority of doubtful VPs (displacement)."""
    out = {}
    q = st.ptracks.quality if st.ptracks is not None else None
    if q is not None:
        med = np.median(q, axis=0)
        bad = [f"{side} (median match quality {m:.2f})" for side, m in zip(("left", "right"), med)
               if m < PILLAR_MIN_QUALITY]
        if bad:
            msg = (f"the pillar top(s) {', '.join(bad)} could not be followed (quality < {PILLAR_MIN_QUALITY:g}): "
                   "the force is not a measurement")
            out["force"] = out["deflection"] = msg
    n_doubt = int((st.tracks.quality < DOUBTFUL_QUALITY).sum())
    if n_doubt > DOUBTFUL_MAJORITY * st.n_vp:
        out["displacement"] = f"{n_doubt} of {st.n_vp} virtual particles are doubtful"
    return out


def _beats(st: _TrackState) -> None:
    """Beats in the force (or the mean deflection without stiffness) and in the mean displacement,
    with shortening, stress and work (:func:`core.beats.analyse_beats`); a signal whose motion is
    within its noise, or whose source could not be tracked, has no beats, and beats within the
    noise are flagged (:func:`core.checks.gate_beats`)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        results, st.tissue = analyse_beats(mean_displacement_um(st.tracks), st.tracks, st.force, st.ptracks,
                                           st.roi_poly, st.s.beats)
    force = st.force
    signals = {"displacement": (mean_displacement_um(st.tracks), "um", st.px)}
    if force is not None:
        k = 1.0
        if force.has_force and force.stiffness_left_uN_per_um is not None:
            k = 0.5 * (force.stiffness_left_uN_per_um + force.stiffness_right_uN_per_um)
        signals["force"] = (force.force_uN, "uN", k * st.px) if force.has_force else None
        signals["deflection"] = (0.5 * (force.deflection_left_um + force.deflection_right_um), "um", st.px)
    untrackable = _untrackable(st)
    gated = False
    for key, b in list(results.items()):
        x, unit, per_px = signals[key]
        sigma = noise_sigma(x, MOTION_FLOOR_PX * per_px)
        st.motion[key] = motion_summary(x, sigma, unit)
        if key in untrackable:
            b, n = gate_beats(b, float("inf"))
            st.motion[key].update(within_noise=True, untrackable=untrackable[key])
            warn(f"no beats in the {key}: {untrackable[key]}.", st.warnings)
            gated = True
        else:
            b, n = gate_beats(b, sigma)
            if st.motion[key]["within_noise"] or (n and b.n_beats == 0):
                if b.n_beats:
                    b, n = gate_beats(b, float("inf"))
                st.motion[key]["within_noise"] = True
                warn(f"no beats in the {key}: it varies by {st.motion[key]['peak']:.3g} {unit} for a noise σ of "
                     f"{sigma:.3g} {unit}, i.e. the motion is within the noise.", st.warnings)
                gated = True
            elif n:
                warn(f"{n} {key} beat(s) have an amplitude below {MIN_BEAT_SNR:g} × the noise σ ({sigma:.3g} "
                     f"{unit}); they are marked in beats.csv.", st.warnings)
        st.motion[key]["beats_within_noise"] = int(n)
        results[key] = b
    if not gated:
        for w in caught:
            warnings.warn(w.message, w.category, stacklevel=3)
    st.beat_results = results


def _warnings(st: _TrackState) -> None:
    """Run-level warnings: most VPs doubtful; the rest state and the lowest level between beats."""
    msg = doubtful_warning(st.tracks.quality, DOUBTFUL_QUALITY)
    if msg:
        warn(msg, st.warnings)
    if st.force is not None and st.rest is not None:
        sig = st.force.force_uN if st.force.has_force else 0.5 * (st.force.deflection_left_um
                                                                   + st.force.deflection_right_um)
        b = st.beat_results.get("force") or st.beat_results.get("deflection")
        key = "lowest_force_between_beats_uN" if st.force.has_force else "lowest_deflection_between_beats_um"
        st.rest[key] = _lowest_between_beats(sig, b.peaks if b is not None else [])


def _lowest_between_beats(signal, peaks) -> float | None:
    """Median over the intervals before each beat of the lowest (3-frame median) value: the
    level the tissue relaxes to between beats, relative to the rest level (None without beats).
    ``summary.json`` ``pillar_tracking.rest.lowest_force_between_beats_uN`` (was
    ``diastolic_force_uN``); not beats.csv's per-beat ``diastolic_force_at_onset_uN``, the
    drift baseline (median of the quiet samples) at each beat's onset (:mod:`core.beats`)."""
    x = np.asarray(signal, float)
    peaks = [int(p) for p in np.asarray(peaks, int)]
    if not peaks:
        return None
    from scipy import ndimage as ndi

    xs = ndi.median_filter(x, size=3, mode="nearest")
    lows, start = [], 0
    for p in peaks:
        if p - start >= 2:
            lows.append(float(xs[start:p].min()))
        start = p
    return float(np.median(lows)) if lows else None


def _summary(st: _TrackState, command: str, truth) -> dict:
    """``summary.json`` of the run."""
    s, ptracks, video, v = st.s, st.ptracks, st.video_arg, st.v
    quality = st.tracks.quality
    stiff = s.pillars.stiffness() if st.have_pillars else None
    pts = st.pillar_pts
    return make_summary(
        command,
        fps=st.fps, pixel_size_um=st.px, axis_yx=st.axis.tolist(), reference_frame=int(st.ref),
        reference_info={**_reference_info_summary(st.rinfo), "reference_frame": int(st.ref),
                        **({"method": "rest state of the pillars", "quiet_motion_frame": int(st.ref0)}
                           if st.rest is not None and st.ref != st.ref0 else {})},
        video={"path": s.video if isinstance(video, (str, Path)) else None, "shape": list(v.shape),
               "dtype": str(getattr(v.data, "dtype", "")), "n_frames": v.n_frames},
        frames=st.check.to_dict(),
        roi=st.roi_poly.tolist() if st.roi_poly is not None else None,
        grid={**s.grid.to_dict(), "n_particles": st.n_vp, "n_rows": int(st.particles.n_rows),
              "n_cols": int(st.particles.n_cols)},
        flow={**s.flow.to_dict(), "bbox": list(map(int, st.flow_result.bbox))},
        pillars=({"left": pts["left"].tolist(), "right": pts["right"].tolist()} if st.have_pillars else None),
        pillar_tracking=({"method": ptracks.method, "radius_px": ptracks.radius_px,
                          "edge_radius_px": {side: d.edge_radius_px for side, d in st.discs.items()},
                          "discs": {side: d.to_dict() for side, d in st.discs.items()},
                          "detected": st.detected,
                          "rest": st.rest,
                          "params": s.pillars.to_dict(),
                          "peak_deflection_left_px": float(np.max(ptracks.deflection_px[:, 0])),
                          "peak_deflection_right_px": float(np.max(ptracks.deflection_px[:, 1]))}
                         if ptracks is not None else None),
        pillar_stiffness_uN_per_um=(list(stiff) if stiff is not None and stiff[0] != stiff[1]
                                    else (stiff[0] if stiff is not None else None)),
        quality={"doubtful_threshold": DOUBTFUL_QUALITY, "n_doubtful": int((quality < DOUBTFUL_QUALITY).sum()),
                 "median": float(np.median(quality))},
        beats={k: b.to_dict() for k, b in st.beat_results.items()},
        metrics={k: {"rate_hz": b.rate_hz, **b.mean, "n_beats": b.n_beats, "n_complete": b.n_complete}
                 for k, b in st.beat_results.items()},
        motion=st.motion,
        warnings=list(st.warnings),
        background=st.background,
        tissue=st.tissue,
        session=s.to_dict(),
        truth=truth,
    )


def _write(st: _TrackState, out_dir, summary: dict, figures: bool = True) -> Path:
    """The run folder, written whole (:func:`core.rundir.write_run`): tracks, force, pillars,
    summary, session, the manifest; beats, strain, shortening and figures
    (:func:`core.outputs.write_track_outputs`)."""
    from .outputs import write_track_outputs

    def extra(folder: Path) -> None:
        if st.ptracks is not None:
            st.ptracks.to_csv(folder / "pillars.csv")
        write_track_outputs(folder, st.tracks, st.force, st.ptracks, st.beat_results, summary,
                            read_frame(st.frames, st.ref, dtype=None), figures=figures)
        st.s.save(folder / "session.json", folder=out_dir)
        write_json(folder / "summary.json", summary)  # for summary.xlsx (written again by write_run)
        write_summary_xlsx(folder)  # when openpyxl is installed (core/excel.py)

    return write_run(out_dir, st.tracks, st.force, summary, extra=extra)
