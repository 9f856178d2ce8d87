"""napari reader: recordings (TIFF stacks, folders of frames, ND2, CZI, AVI/MP4), tracks CSVs
and run folders.

``get_reader`` does only cheap checks and returns ``None`` for anything it cannot open,
so napari can try other readers; an ND2/CZI file whose optional reader library is missing
gets a reader that raises the error naming the extra to install. Recordings become an image layer with
``scale = (1, µm/px, µm/px)`` and ``metadata["eht_vp"] = {fps, pixel_size_um, path}``; a
multi-channel / multi-plane TIFF stack (4-D, 5-D) opens at channel 0 / z-plane 0, the choice in
``metadata["eht_vp"]["planes"]`` (1. Setup ▸ channel / z-plane picks another).
"""

from __future__ import annotations

import csv
from pathlib import Path

VIDEO_SUFFIXES = {".tif", ".tiff", ".avi", ".mp4", ".mov", ".m4v", ".mkv", ".nd2", ".czi"}
FRAME_SUFFIXES = {".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp"}


def _csv_header(path: Path) -> list[str]:
    try:
        with open(path, newline="") as fh:
            return [h.strip() for h in next(csv.reader(fh), [])]
    except (OSError, UnicodeDecodeError):
        return []


def get_reader(path):
    """Return a reader function for ``path`` or ``None`` when this plugin cannot read it."""
    if isinstance(path, (list, tuple)):
        if len(path) != 1:
            return None
        path = path[0]
    p = Path(path)
    if p.is_dir():
        if (p / "tracks.csv").is_file():
            return _read_run_dir
        if not any(f.suffix.lower() in FRAME_SUFFIXES for f in p.iterdir() if f.is_file()):
            return None
        return _video_reader(p)
    if not p.is_file():
        return None
    suffix = p.suffix.lower()
    if suffix == ".csv":
        header = _csv_header(p)
        if {"track_id", "frame", "y_px", "x_px"} <= set(header):
            return _read_tracks_csv
        if {"y_px", "x_px"} <= set(header):
            return _read_points_csv
        return None
    if suffix in VIDEO_SUFFIXES:
        return _video_reader(p)
    return None


def _video_reader(p: Path):
    from ..core.video import missing_extra

    missing = missing_extra(p)
    if missing is not None:
        def explain(_path):
            raise missing

        return explain
    from ._layers import read_recording

    try:
        got = read_recording(p)  # a 4-D/5-D TIFF stack: channel 0 / z-plane 0 (1. Setup picks another)
    except Exception:  # noqa: BLE001 - a reader must never raise while probing
        return None
    if got is None:
        return None

    def reader(_path):
        from ._layers import video_layer_data

        return [video_layer_data(got[0], planes=got[1])]

    return reader


def _read_tracks_csv(path):
    from ..core.tracks import Tracks
    from ._layers import tracks_layer_data

    p = Path(path[0] if isinstance(path, (list, tuple)) else path)
    tracks = Tracks.from_csv(p)
    return [tracks_layer_data(tracks, name=p.stem)]


def _read_points_csv(path):
    import numpy as np
    import pandas as pd

    from ._layers import LEFT_PILLAR_COLOR, RIGHT_PILLAR_COLOR, spatial_scale, with_meta

    p = Path(path[0] if isinstance(path, (list, tuple)) else path)
    df = pd.read_csv(p)
    coords = ["y_px", "x_px"]
    if "frame" in df.columns:
        coords = ["frame"] + coords
    data = df[coords].to_numpy(float)
    px = None
    if "x_um" in df.columns:
        nz = df["x_px"].abs() > 1e-9
        ratio = (df["x_um"][nz] / df["x_px"][nz]).dropna()
        px = float(np.median(ratio)) if len(ratio) else None
    skip = {"point", "frame", "y_px", "x_px", "y_um", "x_um"}
    features = {c: df[c].to_numpy() for c in df.columns if c not in skip}
    role = "pillars" if "side" in features else ("particles" if "id" in features else None)
    kwargs = {
        "name": p.stem, "features": features, "scale": spatial_scale(px, data.shape[1]),
        "metadata": with_meta({}, role=role, pixel_size_um=px),
    }
    if role == "pillars":
        kwargs.update(face_color="side", face_color_cycle=[LEFT_PILLAR_COLOR, RIGHT_PILLAR_COLOR],
                      symbol="cross", size=10)
    else:
        kwargs.update(size=4)
    return [(data, kwargs, "points")]


def _read_run_dir(path):
    """A run folder: the recording (when its path resolves), ROI, pillars, particles, tracks and
    pillar discs, from its session and summary (see :mod:`._runfolder`)."""
    from ._runfolder import run_folder_layers

    p = Path(path[0] if isinstance(path, (list, tuple)) else path)
    return run_folder_layers(p)
