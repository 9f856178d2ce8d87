"""Overlay movie of a tracking run: the recording with the virtual particles, their magnified
displacement vectors and the tracked pillar discs, written with OpenCV's ``VideoWriter``.

Each output frame shows frame t of the recording (grey levels stretched between the 1st and
99.5th percentile of the rest frame), cropped to the tissue and pillars (``crop``) and scaled up
(``scale``), with

* every particle as a dot at its tracked position (green: trustworthy, red: doubtful quality),
* an arrow from its rest position along its displacement × ``magnify``,
* each pillar's tracked disc (circle of the tracking radius at its tracked centre),
* the time, the tissue force (or deflection) and a scale bar.

Use :func:`overlay_frames` for the frames themselves (RGB uint8, e.g. a GUI preview) and
:func:`write_overlay_movie` for a file (``.mp4`` → codec ``mp4v``, ``.avi`` → ``MJPG``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .errors import InputError
from .frames import read_frame
from .params import Params

__all__ = ["MovieParams", "overlay_frames", "write_overlay_movie", "MovieInputs", "movie_inputs"]

_CODECS = {".mp4": "mp4v", ".m4v": "mp4v", ".mov": "mp4v", ".avi": "MJPG", ".mkv": "MJPG"}
_GOOD = (60, 200, 60)
_BAD = (230, 50, 50)
_ARROW = (255, 220, 0)
_PILLAR = (0, 170, 255)


@dataclasses.dataclass
class MovieParams(Params):
    """Overlay movie settings.

    magnify : displacement vector magnification (arrow length = displacement × magnify).
    fps : output frame rate (frames/s; None: the recording's).
    scale : output pixels per video pixel (None: so that the longer side is ~960 px, 1–4×).
    crop : crop to the tissue and pillars (+ ``margin_px``); False: the whole frame.
    margin_px : crop margin (video px).
    frames : (start, stop) frame range (None: all).
    """

    magnify: float = 10.0
    fps: float | None = None
    scale: float | None = None
    crop: bool = True
    margin_px: int = 30
    frames: list | None = None

    param_prefix = "movie"

    def __post_init__(self):
        if not (self.magnify > 0):
            raise InputError(f"magnify must be > 0, got {self.magnify!r}.", param=self.param_of("magnify"))
        if self.fps is not None and not self.fps > 0:
            raise InputError(f"movie fps must be > 0, got {self.fps!r}.", param=self.param_of("fps"))
        if self.scale is not None and not 0.1 <= self.scale <= 16:
            raise InputError(f"movie scale must be in [0.1, 16], got {self.scale!r}.", param=self.param_of("scale"))


@dataclasses.dataclass
class MovieInputs:
    """What a movie needs from a run: frames, tracks, pillar positions (T, 2, 2) px and radii,
    force (T,) with its unit, ROI."""

    frames: object
    tracks: object
    pillars_px: np.ndarray | None = None
    pillar_radius_px: dict | None = None
    signal: np.ndarray | None = None
    signal_label: str = ""
    roi: np.ndarray | None = None


def movie_inputs(run, video=None) -> MovieInputs:
    """Gather a run folder's (or a :class:`core.rundir.RunData`'s) inputs for the movie.

    video : the recording (path, :class:`core.video.Video` or (T, Y, X) array); default the
        session's / summary's video path. Raises :class:`InputError` (``param="video"``) when it
        cannot be found, or when its frame count differs from the tracks'.
    """
    from .rundir import RunData, read_run
    from .video import Video, read_video

    run = run if isinstance(run, RunData) else read_run(run)
    s = run.summary or {}
    channel = z = time_axis = position = None
    if video is None:
        # the session's path (resolved against its folder), then the summary's as typed (relative
        # to the working directory of the track run: try here and beside the run folder)
        cands = []
        if run.path is not None and (Path(run.path) / "session.json").is_file():
            from .session import Session

            sess = Session.load(Path(run.path) / "session.json")
            channel, z, time_axis, position = sess.channel, sess.z, sess.time_axis, sess.position
            if sess.video:
                cands.append(Path(sess.video))
        typed = (s.get("video") or {}).get("path")
        if typed:
            cands.append(Path(typed))
            if run.path is not None and not Path(typed).is_absolute():
                cands.append(Path(run.path).resolve().parent / typed)
        found = [c for c in cands if c.exists()]
        if not found:
            where = ", ".join(str(c) for c in cands) or "nowhere (no video path in the run)"
            raise InputError(f"The recording of run {run.path} is not found (looked at {where}); "
                             "pass the recording as video=.", param="video")
        video = found[0]
    if isinstance(video, (str, Path)):
        v = read_video(video, channel=channel, z=z, time_axis=time_axis, position=position)
    elif isinstance(video, Video):
        v = video
    else:
        v = Video.from_array(np.asarray(video))
    tracks = run.tracks
    if v.n_frames != tracks.n_frames:
        raise InputError(f"The video has {v.n_frames} frames but the run's tracks have {tracks.n_frames}; "
                         "pass the recording this run was tracked from as video=.", param="video")
    pillars_px = radius = None
    if run.path is not None and (Path(run.path) / "pillars.csv").is_file():
        d = np.genfromtxt(Path(run.path) / "pillars.csv", delimiter=",", names=True)
        pillars_px = np.stack([np.column_stack([d["left_y_px"], d["left_x_px"]]),
                               np.column_stack([d["right_y_px"], d["right_x_px"]])], axis=1)
        radius = (s.get("pillar_tracking") or {}).get("radius_px")
    signal, label = None, ""
    if run.force is not None:
        if run.force.has_force:
            signal, label = run.force.force_uN, "force {:.3g} uN"
        else:
            signal, label = 0.5 * (run.force.deflection_left_um + run.force.deflection_right_um), "deflection {:.3g} um"
    roi = np.asarray(s["roi"], float) if s.get("roi") is not None else None
    return MovieInputs(v.data, tracks, pillars_px, radius, signal, label, roi)


def _crop_box(inp: MovieInputs, shape, params: MovieParams):
    if not params.crop:
        return 0, shape[0], 0, shape[1]
    pts = [inp.tracks.positions_px.reshape(-1, 2)]
    if inp.roi is not None:
        pts.append(inp.roi)
    if inp.pillars_px is not None:
        r = max((inp.pillar_radius_px or {}).values(), default=0.0)
        c = inp.pillars_px[0]
        pts.append(np.vstack([c - r, c + r]))
    p = np.vstack(pts)
    m = params.margin_px
    y0, x0 = np.maximum(np.floor(p.min(0) - m), 0).astype(int)
    y1, x1 = np.minimum(np.ceil(p.max(0) + m), shape).astype(int)
    return int(y0), int(y1), int(x0), int(x1)


def _stretch(frame, lo, hi):
    f = (np.asarray(frame, np.float32) - lo) * (255.0 / max(hi - lo, 1e-12))
    return np.clip(f, 0, 255).astype(np.uint8)


def _label(img, text, org, fs):
    """White text with a dark outline (readable on any background)."""
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 1, cv2.LINE_AA)


def overlay_frames(inputs: MovieInputs, params: MovieParams | None = None) -> Iterator[np.ndarray]:
    """Yield the overlay frames, (H, W, 3) RGB uint8 (see the module docstring)."""
    import cv2

    p = params or MovieParams()
    frames, tr = inputs.frames, inputs.tracks
    T = tr.n_frames
    start, stop = (0, T) if p.frames is None else (int(p.frames[0]), int(p.frames[1]))
    if not 0 <= start < stop <= T:
        raise InputError(f"movie frame range {p.frames} must lie within 0..{T}.",
                         param=MovieParams.param_of("frames"))
    ref = read_frame(frames, tr.reference_frame, dtype=np.float64)
    shape = ref.shape[:2]
    y0, y1, x0, x1 = _crop_box(inputs, shape, p)
    lo, hi = np.percentile(ref[y0:y1, x0:x1], [1, 99.5])
    scale = p.scale if p.scale is not None else float(np.clip(960.0 / max(y1 - y0, x1 - x0), 1.0, 4.0))
    W = int(round((x1 - x0) * scale)) // 2 * 2  # even sizes for the codecs
    H = int(round((y1 - y0) * scale)) // 2 * 2
    SH = 4  # sub-pixel drawing: OpenCV's fixed-point shift
    f = scale * (1 << SH)

    def pt(yx):
        return int(round((yx[1] - x0 + 0.5) * f - 0.5 * (1 << SH))), int(round((yx[0] - y0 + 0.5) * f - 0.5 * (1 << SH)))

    rest = tr.positions_px[tr.reference_frame]
    good = tr.quality >= 0.5
    dot = max(2, int(round(1.5 * scale)))  # output px
    line = max(1, int(round(scale / 2)))
    px_um = tr.pixel_size_um
    bar_um = float(10 ** np.floor(np.log10(max((x1 - x0) * px_um / 5, 1e-9))))
    bar_px = bar_um / px_um * scale
    fs = max(0.55, 0.5 * H / 480)
    for t in range(start, stop):
        img = _stretch(read_frame(frames, t, (y0, y1, x0, x1)), lo, hi)
        img = cv2.resize(img, (W, H), interpolation=cv2.INTER_LINEAR)
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        if inputs.pillars_px is not None:
            for side, k in (("left", 0), ("right", 1)):
                r = (inputs.pillar_radius_px or {}).get(side)
                if r:
                    cv2.circle(img, pt(inputs.pillars_px[t, k]), int(round(r * f)), _PILLAR, line, cv2.LINE_AA, SH)
                cv2.drawMarker(img, tuple(v >> SH for v in pt(inputs.pillars_px[t, k])), _PILLAR,
                               cv2.MARKER_CROSS, int(8 * max(scale, 1)), line)
        pos = tr.positions_px[t]
        tip = rest + p.magnify * (pos - rest)
        for j in range(pos.shape[0]):
            a, b = pt(rest[j]), pt(tip[j])
            if a != b:
                cv2.arrowedLine(img, a, b, _ARROW, line, cv2.LINE_AA, SH, 0.25)
            cv2.circle(img, pt(pos[j]), dot << SH, _GOOD if good[j] else _BAD, -1, cv2.LINE_AA, SH)
        text = f"t = {t / tr.fps:6.3f} s  frame {t}"
        if inputs.signal is not None:
            text += "   " + inputs.signal_label.format(float(inputs.signal[t]))
        text += f"   vectors x{p.magnify:g}"
        _label(img, text, (8, int(22 * fs / 0.5)), fs)
        yb = H - 12
        cv2.line(img, (10, yb), (10 + int(round(bar_px)), yb), (0, 0, 0), 5)
        cv2.line(img, (10, yb), (10 + int(round(bar_px)), yb), (255, 255, 255), 3)
        _label(img, f"{bar_um:g} um", (10, yb - 8), fs * 0.9)
        yield img


def write_overlay_movie(run, out_path, video=None, params: MovieParams | None = None,
                        progress: Callable[[int, int], object] | None = None) -> Path:
    """Write the overlay movie of ``run`` (a run folder or :class:`RunData`) to ``out_path``.

    The container follows the extension (``.mp4``/``.m4v``/``.mov``: mp4v; ``.avi``/``.mkv``:
    MJPG). The file is written to a temporary name and renamed when complete. ``progress(done,
    total)`` is called after every frame (raise from it to cancel). Returns the path.
    """
    import cv2

    from .atomic import atomic_path

    p = params or MovieParams()
    out = Path(out_path)
    codec = _CODECS.get(out.suffix.lower())
    if codec is None:
        raise InputError(f"{out}: unknown movie format {out.suffix!r}; use one of {sorted(_CODECS)} (e.g. F.mp4).",
                         param="out_path")
    inp = movie_inputs(run, video)
    tr = inp.tracks
    fps = float(p.fps or tr.fps)
    start, stop = (0, tr.n_frames) if p.frames is None else (int(p.frames[0]), int(p.frames[1]))
    total = max(stop - start, 0)
    with atomic_path(out) as tmp:
        writer = None
        try:
            for i, img in enumerate(overlay_frames(inp, p)):
                if writer is None:
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), fps, (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        raise InputError(f"OpenCV cannot write {out.suffix} files with codec {codec} here; "
                                         "write an .avi file instead.", param="out_path")
                writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                if progress is not None:
                    progress(i + 1, total)
        finally:
            if writer is not None:
                writer.release()
    return out
