"""A run folder as napari layers (no Qt, no viewer): what *File ▸ Open Folder* on a run folder
and the workflow's *Open results folder…* show.

From the run's ``session.json`` and ``summary.json``: the recording (when its path still
resolves), the ROI, the pillar points, the virtual particles at rest (with their quality),
the VP tracks, the tracked pillar centres and discs (``pillars.csv``). The tracks layer carries
``run_dir`` so that the Track, Model and Fit steps read the run (force, beats) from it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _layers as L


def default_run_folder(video_path: str | None, name: str = "recording") -> Path:
    """Where results go unless the user picks a folder: ``<recording>.eht-vp`` next to the
    recording when that folder is writable, else ``~/eht-vp-results/<name>``."""
    import os

    if video_path:
        p = Path(video_path)
        parent = p.parent
        stem = p.stem if (p.is_file() or p.suffix) else p.name
        if parent.is_dir() and os.access(parent, os.W_OK):
            return parent / f"{stem}.eht-vp"
        name = stem
    safe = "".join(c if (c.isalnum() or c in "-_.") else "_" for c in str(name)) or "recording"
    return Path.home() / "eht-vp-results" / safe


def resolve_video(run_dir: Path, session, summary: dict) -> tuple[str | None, str | None]:
    """(existing path of the run's recording or None, the path the run names)."""
    named = None
    candidates = []
    if session is not None and session.video:
        named = session.video
        candidates.append(Path(session.video))
    v = (summary.get("video") or {}).get("path")
    if v:
        named = named or v
        candidates += [Path(v), run_dir / v, run_dir.parent / v]
    for c in candidates:
        if c.exists():
            return str(c), named
    return None, named


def pillar_centres_from_csv(path: Path) -> np.ndarray | None:
    """(T, 2, 2) tracked pillar centres [[y_L, x_L], [y_R, x_R]] px from ``pillars.csv``."""
    import pandas as pd

    if not path.is_file():
        return None
    df = pd.read_csv(path)
    need = ("left_y_px", "left_x_px", "right_y_px", "right_x_px")
    if not all(c in df.columns for c in need):
        return None
    return np.stack([df[["left_y_px", "left_x_px"]].to_numpy(float), df[["right_y_px", "right_x_px"]].to_numpy(float)],
                    axis=1)


def beat_markers_from_summary(summary: dict) -> tuple[dict, dict | None]:
    """(markers {"onset": [s], "peak": [s]}, per-beat table) from ``summary["beats"]`` (force
    beats when present, else deflection, else displacement)."""
    beats = summary.get("beats") or {}
    for key in ("force", "deflection", "displacement"):
        b = beats.get(key)
        if not b or not b.get("beats"):
            continue
        rows = b["beats"]
        cols = list(rows[0].keys())
        table = {c: [r.get(c) for r in rows] for c in cols}
        markers = {"onset": [r["onset_s"] for r in rows if r.get("onset_s") is not None],
                   "peak": [r["peak_s"] for r in rows if r.get("peak_s") is not None]}
        return markers, table
    return {}, None


def run_folder_layers(run_dir, gain: float | None = None) -> list:
    """Layer data tuples for a run folder (see the module docstring). ``gain``: display
    magnification of the motion (None: automatic)."""
    from ..core.rundir import read_run
    from ..core.session import Session

    p = Path(run_dir)
    run = read_run(p)
    summary = run.summary
    session = None
    if (p / "session.json").is_file():
        try:
            session = Session.load(p / "session.json")
        except Exception:  # noqa: BLE001 - an unreadable session: show what the run has
            session = None
    tracks = run.tracks
    px, fps = tracks.pixel_size_um, tracks.fps
    gain = L.auto_gain(tracks) if gain is None else gain
    layers = []
    video_path, named = resolve_video(p, session, summary)
    if video_path is not None:
        got = L.read_recording(video_path, channel=session.channel if session is not None else None,
                               z=session.z if session is not None else None,
                               position=session.position if session is not None else None)
        if got is not None:
            video = got[0].with_metadata(fps=fps, pixel_size_um=px)
            data, kwargs, kind = L.video_layer_data(video, planes=got[1])
            extra = {}
            if session is not None:
                pp = session.pillars.to_dict()
                pp.pop("left", None)
                pp.pop("right", None)
                extra = {"pillar_params": pp, "grid_params": session.grid.to_dict(),
                         "flow_params": session.flow.to_dict(), "beat_params": session.beats.to_dict()}
            k = summary.get("pillar_stiffness_uN_per_um")
            if k is not None:
                extra["pillar_stiffness_uN_per_um"] = [float(k), float(k)] if np.isscalar(k) else list(k)
            kwargs["metadata"] = L.with_meta(kwargs["metadata"], **extra)
            layers.append((data, kwargs, kind))
        else:
            video_path = None
    roi = summary.get("roi") or (session.roi if session is not None else None)
    if roi is not None:
        layers.append(L.roi_layer_data(roi, px))
    pillars = summary.get("pillars")
    if pillars:
        layers.append(L.pillar_layer_data(pillars, px))
    rest = tracks.positions_px[tracks.reference_frame]
    data, kwargs, kind = L.particles_layer_data(rest, tracks.track_id, tracks.row, tracks.col, px)
    kwargs["features"]["quality"] = np.asarray(tracks.quality, float)
    kwargs["feature_defaults"]["quality"] = np.nan  # a point added by hand: not measured yet
    kwargs["metadata"] = L.with_meta(kwargs["metadata"], axis_yx=np.asarray(tracks.axis_yx, float).tolist())
    layers.append((data, kwargs, kind))
    extra = {"run_dir": str(p)}
    if video_path is None and named:
        extra["video_missing"] = str(named)
    layers.append(L.tracks_layer_data(tracks, name="VP tracks", extra_meta=extra, gain=gain))
    centres = pillar_centres_from_csv(p / "pillars.csv")
    if centres is not None and centres.shape[0] == tracks.n_frames:
        layers.append(pillar_tracks_layer_data(centres, tracks, gain))
        radius = (summary.get("pillar_tracking") or {}).get("radius_px")
        layers.append(L.pillar_discs_data(centres, radius, tracks.reference_frame, gain, px, fps))
    return layers


def pillar_tracks_layer_data(centres_px, like_tracks, gain: float = 1):
    """Tracks layer of the two pillar centres (ids 0 = left, 1 = right)."""
    from ..core.tracks import Tracks

    t = Tracks(positions_px=np.asarray(centres_px, float), track_id=[0, 1], row=[-1, -1], col=[-1, -1],
               fps=like_tracks.fps, pixel_size_um=like_tracks.pixel_size_um, axis_yx=like_tracks.axis_yx,
               reference_frame=like_tracks.reference_frame)
    data, kwargs, kind = L.tracks_layer_data(t, name="pillar tracks", role="pillar_tracks", colormap="plasma",
                                             gain=gain)
    kwargs.update(tail_width=4)
    return data, kwargs, kind
