"""Conversions between core objects and napari layer data (no Qt, no viewer).

Everything here is plain data in, plain data out, so the reader, the writer, the sample
data and the widgets share one definition of how a recording, a particle grid or a set of
tracks looks as a napari layer:

* Images carry ``metadata["eht_vp"] = {"fps", "pixel_size_um", "path"}`` and
  ``scale = (1, µm/px, µm/px)`` so the viewer shows µm; the layer *data* stay in px.
* Points and Shapes layers made by the plugin are 2-D (y, x) in px with
  ``scale = (µm/px, µm/px)``; they are shown on every frame.
* Tracks layers hold ``[track_id, frame, y_px, x_px]`` with every column of the tidy tracks
  CSV (:data:`napari_eht_vp.core.tracks.TRACK_COLUMNS`) as features plus ``disp_um`` (the
  displacement magnitude, µm) used for colouring.

``metadata["eht_vp"]["role"]`` names what a layer is for ("roi", "pillars", "particles",
"tracks", "pillar_tracks", "pillar_discs", "model", "residual"), so widgets can offer the right
layers.

Display magnification: EHT motion is 1–2 px at rest-to-peak, invisible at the default zoom.
Tracks, pillar discs and model nodes can be drawn with their motion magnified
(``display_gain`` ×5, ×10, ×20: drawn position = rest + gain × displacement, named in the
layer name); the layer features and everything saved keep the true values, and
:func:`tracks_from_layer` undoes the gain.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import InputError, MetadataError
from ..core.tracks import Tracks

META = "eht_vp"

#: colours used consistently by the widgets
LEFT_PILLAR_COLOR = "#ff7f0e"
RIGHT_PILLAR_COLOR = "#1f77b4"
PARTICLE_COLOR = "#00e5ff"
MODEL_COLOR = "#ff00ff"
ROI_EDGE_COLOR = "#ffd700"

LayerData = tuple[Any, dict, str]

#: the display magnifications offered for motion (× displacement)
DISPLAY_GAINS = (1, 5, 10, 20)
#: automatic magnification: the largest gain that draws the typical peak motion at most this long (px)
AUTO_GAIN_TARGET_PX = 25.0
#: roles of the layers the plugin makes
ROLES = ("image", "roi", "pillars", "particles", "tracks", "pillar_tracks", "pillar_discs", "model", "residual")


# -- metadata helpers ---------------------------------------------------------------------------
def eht_meta(metadata: dict | None) -> dict:
    """The plugin's sub-dictionary of a layer's metadata (empty dict when absent)."""
    if not metadata:
        return {}
    out = metadata.get(META)
    return dict(out) if isinstance(out, dict) else {}


def with_meta(metadata: dict | None, **fields) -> dict:
    """A copy of ``metadata`` with ``fields`` merged into its ``eht_vp`` entry."""
    md = dict(metadata or {})
    sub = eht_meta(md)
    sub.update({k: v for k, v in fields.items()})
    md[META] = sub
    return md


def physical_from_layer(metadata: dict | None, scale=None) -> tuple[float | None, float | None]:
    """(fps, µm/px) of a layer: from its plugin metadata, else µm/px from a non-unit scale."""
    sub = eht_meta(metadata)
    fps = sub.get("fps")
    px = sub.get("pixel_size_um")
    if px is None and scale is not None:
        s = np.asarray(scale, float)
        if s.size >= 2 and np.isclose(s[-1], s[-2]) and not np.isclose(s[-1], 1.0):
            px = float(s[-1])
    return (float(fps) if fps else None), (float(px) if px else None)


def spatial_scale(pixel_size_um: float | None, ndim: int) -> tuple[float, ...]:
    """Layer scale: 1 for leading (time) axes, µm/px for the last two axes."""
    p = float(pixel_size_um) if pixel_size_um else 1.0
    return tuple([1.0] * (ndim - 2) + [p, p])


# -- images -------------------------------------------------------------------------------------
def video_layer_data(video, name: str | None = None, planes: dict | None = None) -> LayerData:
    """Image layer data for a :class:`napari_eht_vp.core.video.Video` (lazy data kept).
    ``planes``: the channel / z-plane choice of a 4-D/5-D stack, ``{"channel": (index, count),
    "z": (index, count)}`` (kept as ``metadata["eht_vp"]["planes"]``; 1. Setup shows the choice)."""
    data = video.data
    name = name or (Path(video.path).stem if getattr(video, "path", None) else "recording")
    meta = with_meta(
        {}, fps=video.fps, pixel_size_um=video.pixel_size_um, file_fps=video.fps, file_pixel_size_um=video.pixel_size_um,
        path=str(video.path) if getattr(video, "path", None) else None, role="image",
        **({"planes": {k: [int(i), int(n)] for k, (i, n) in planes.items()}} if planes else {}),
    )
    kwargs = {"name": name, "metadata": meta, "scale": spatial_scale(video.pixel_size_um, np.ndim(data))}
    return data, kwargs, "image"


def read_recording(path, channel: int | None = None, z: int | None = None, position: int | None = None):
    """``(video, planes)`` of the recording at ``path``, or None when it cannot be read. A 4-D/5-D
    stack (TIFF, ND2, CZI) is read at the given ``channel`` / ``z`` / ``position`` (0 where not
    given); ``planes`` is then ``{"channel": (index, count), ...}`` for :func:`video_layer_data`,
    else None."""
    from ..core.video import stack_planes, try_read_video

    counts = stack_planes(path)
    chosen = {"channel": channel, "z": z, "position": position}
    planes = {k: (int(chosen[k] or 0), n) for k, n in counts.items()}
    video = try_read_video(path, **{k: i for k, (i, _) in planes.items()})
    if video is None:
        return None
    return video, (planes or None)


def chosen_planes(metadata: dict | None) -> dict:
    """``{"channel": i, "z": j, "position": k}`` chosen for the recording of an image layer (only
    the axes the file has; empty for a plain stack): what the session file's entries hold."""
    return {k: int(v[0]) for k, v in (eht_meta(metadata).get("planes") or {}).items()}


def video_from_layer(data, metadata: dict | None, scale=None, fps=None, pixel_size_um=None):
    """A core ``Video`` on an image layer's data (no copy), with fps and µm/px from the
    layer (or the overrides given)."""
    from ..core.video import Video

    lfps, lpx = physical_from_layer(metadata, scale)
    fps = fps if fps else lfps
    pixel_size_um = pixel_size_um if pixel_size_um else lpx
    arr = data
    if np.ndim(arr) == 4 and np.shape(arr)[-1] in (3, 4):  # RGB(A) video: luminance
        arr = np.asarray(arr, float)[..., :3] @ np.array([0.299, 0.587, 0.114])
    if np.ndim(arr) != 3:
        raise InputError(
            f"The image layer has shape {np.shape(data)}; a recording must be a time series "
            "(frames, y, x). Open the video as a stack or pick another layer."
        )
    video = Video.from_array(arr, fps=fps, pixel_size_um=pixel_size_um)
    sub = eht_meta(metadata)
    if sub.get("path"):
        video.path = sub["path"]
    return video


# -- particles and pillars ---------------------------------------------------------------------
def particles_layer_data(positions_px, track_id, row, col, pixel_size_um=None,
                         name: str = "virtual particles") -> LayerData:
    """Points layer data for virtual particles with ``id``/``row``/``col`` features."""
    pos = np.asarray(positions_px, float).reshape(-1, 2)
    features = {
        "id": np.asarray(track_id, int).reshape(-1),
        "row": np.asarray(row, int).reshape(-1),
        "col": np.asarray(col, int).reshape(-1),
    }
    kwargs = {
        "name": name, "features": features, "size": 4, "face_color": PARTICLE_COLOR,
        "border_color": "black", "border_width": 0.1, "scale": spatial_scale(pixel_size_um, 2),
        "metadata": with_meta({}, role="particles", pixel_size_um=pixel_size_um),
        "feature_defaults": {"id": -1, "row": -1, "col": -1},
    }
    return pos, kwargs, "points"


def particles_from_points(data, features) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(positions_px (N, 2), id, row, col) from a particles Points layer.

    Points added by hand (id < 0 or missing) get fresh ids above the largest one, and
    row = col = -1 (not on the grid).
    """
    pos = np.asarray(data, float)
    if pos.ndim != 2 or pos.shape[0] == 0:
        raise InputError("The virtual-particle layer is empty; generate a grid in Setup or add points.")
    pos = pos[:, -2:]
    n = pos.shape[0]

    def col(name, default):
        if features is not None and name in features and len(features[name]) == n:
            return np.asarray(features[name], float)
        return np.full(n, float(default))

    ids = col("id", -1)
    ids = np.where(np.isfinite(ids), ids, -1).astype(int)
    row = np.nan_to_num(col("row", -1), nan=-1).astype(int)
    colm = np.nan_to_num(col("col", -1), nan=-1).astype(int)
    # duplicates (e.g. copy-pasted points) and missing ids become new ids
    seen: set[int] = set()
    next_id = int(ids.max()) + 1 if n else 0
    next_id = max(next_id, 0)
    for i in range(n):
        if ids[i] < 0 or ids[i] in seen:
            ids[i] = next_id
            next_id += 1
            row[i] = colm[i] = -1
        seen.add(int(ids[i]))
    return pos, ids, row, colm


def pillar_layer_data(pillars: dict, pixel_size_um=None, name: str = "pillars") -> LayerData:
    """Points layer for pillar points ``{"left": [[y, x], ...], "right": [...]}`` (px), with a
    ``side`` feature ("left"/"right")."""
    pts, side = [], []
    for key in ("left", "right"):
        for p in np.asarray(pillars.get(key, []), float).reshape(-1, 2):
            pts.append(p)
            side.append(key)
    data = np.asarray(pts, float).reshape(-1, 2)
    kwargs = {
        "name": name, "features": {"side": np.asarray(side, dtype=object)},
        "face_color": "side",
        "face_color_cycle": [LEFT_PILLAR_COLOR, RIGHT_PILLAR_COLOR],
        "size": 10, "symbol": "cross", "border_color": "white", "border_width": 0.05,
        "scale": spatial_scale(pixel_size_um, 2),
        "metadata": with_meta({}, role="pillars", pixel_size_um=pixel_size_um),
        "feature_defaults": {"side": "left"},
    }
    return data, kwargs, "points"


def pillars_from_points(data, features) -> dict:
    """``{"left": [[y, x], ...], "right": [...]}`` (px) from a pillar Points layer.

    Uses the ``side`` feature; without it, points left of the median x are left pillars.
    """
    pos = np.asarray(data, float)
    if pos.ndim != 2 or pos.shape[0] < 2:
        raise InputError("Place at least one point on each pillar top (two points) in the pillar layer.")
    pos = pos[:, -2:]
    side = None
    if features is not None and "side" in features and len(features["side"]) == pos.shape[0]:
        side = np.asarray([str(s).lower() for s in features["side"]])
    if side is None or not ({"left", "right"} <= set(side)):
        order = np.argsort(pos[:, 1])
        side = np.empty(pos.shape[0], dtype=object)
        half = pos.shape[0] // 2
        side[order[:half]] = "left"
        side[order[half:]] = "right"
    out = {"left": pos[side == "left"].tolist(), "right": pos[side == "right"].tolist()}
    if not out["left"] or not out["right"]:
        raise InputError("The pillar layer needs at least one 'left' and one 'right' point.")
    return out


def roi_layer_data(polygon_yx, pixel_size_um=None, name: str = "ROI") -> LayerData:
    """Shapes layer with one polygon (px)."""
    poly = np.asarray(polygon_yx, float).reshape(-1, 2)
    kwargs = {
        "name": name, "shape_type": "polygon", "edge_color": ROI_EDGE_COLOR, "edge_width": 2,
        "face_color": "transparent", "scale": spatial_scale(pixel_size_um, 2),
        "metadata": with_meta({}, role="roi", pixel_size_um=pixel_size_um),
    }
    return [poly], kwargs, "shapes"


def roi_from_shapes(data) -> np.ndarray:
    """The ROI polygon (K, 2) px from a Shapes layer: its largest shape."""
    shapes = [np.asarray(s, float)[:, -2:] for s in (data or []) if len(s) >= 3]
    if not shapes:
        raise InputError("The ROI layer has no polygon; press 'Suggest ROI' or draw one (at least 3 vertices).")

    def area(p):
        y, x = p[:, 0], p[:, 1]
        return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))

    return max(shapes, key=area)


# -- tracks -------------------------------------------------------------------------------------
def magnified(positions_px, reference_frame: int, gain: float) -> np.ndarray:
    """Positions (T, N, 2) drawn with the motion magnified: rest + gain × (position − rest)."""
    pos = np.asarray(positions_px, float)
    if gain == 1:
        return pos
    rest = pos[int(reference_frame)]
    return rest + float(gain) * (pos - rest)


def auto_gain(tracks: Tracks) -> int:
    """The display magnification (one of :data:`DISPLAY_GAINS`) that makes the 95th percentile
    of the displacement about :data:`AUTO_GAIN_TARGET_PX` long (at most)."""
    d = tracks.positions_px - tracks.positions_px[tracks.reference_frame]
    p95 = float(np.percentile(np.hypot(d[..., 0], d[..., 1]), 95)) if d.size else 0.0
    best = DISPLAY_GAINS[0]
    for g in DISPLAY_GAINS:
        if g * p95 <= AUTO_GAIN_TARGET_PX:
            best = g
    return int(best)


def gain_suffix(gain: float) -> str:
    return "" if gain == 1 else f" (motion ×{gain:g})"


def tracks_layer_data(tracks: Tracks, name: str = "VP tracks", role: str = "tracks",
                      colormap: str = "turbo", extra_meta: dict | None = None, gain: float = 1) -> LayerData:
    """Tracks layer data with every per-frame quantity as a feature, coloured by the
    displacement magnitude ``disp_um`` (µm); positions drawn with the motion × ``gain``."""
    data, features = tracks.to_napari()
    features = dict(features)
    features["disp_um"] = np.hypot(features["disp_par_um"], features["disp_perp_um"])
    if gain != 1:
        shown = dataclasses.replace(tracks, positions_px=magnified(tracks.positions_px, tracks.reference_frame, gain))
        data = shown.to_napari()[0]
    meta = with_meta(
        {}, role=role, fps=tracks.fps, pixel_size_um=tracks.pixel_size_um,
        axis_yx=np.asarray(tracks.axis_yx, float).tolist(), reference_frame=int(tracks.reference_frame),
        display_gain=float(gain), **(extra_meta or {}),
    )
    kwargs = {
        "name": name + gain_suffix(gain), "features": features, "color_by": "disp_um", "colormap": colormap,
        "tail_length": int(min(max(tracks.n_frames, 1), 300)), "tail_width": 3, "head_length": 0,
        "scale": spatial_scale(tracks.pixel_size_um, 3), "metadata": meta,
    }
    return data, kwargs, "tracks"


def pillar_discs_data(centres_px, radius_px: dict | None, reference_frame: int, gain: float = 1,
                      pixel_size_um=None, fps=None) -> LayerData:
    """Points layer drawing the tracked pillar discs: one ring per pillar and frame
    ([frame, y, x] px, size = the disc diameter), the motion × ``gain``.

    centres_px : (T, 2, 2) [[y_L, x_L], [y_R, x_R]] tracked disc centres; radius_px :
    {"left": r, "right": r} (px) of the tracked discs (default 10 px when unknown)."""
    c = magnified(np.asarray(centres_px, float), reference_frame, gain)
    T = c.shape[0]
    frames = np.repeat(np.arange(T), 2)
    data = np.column_stack([frames, c.reshape(-1, 2)])
    r = dict(radius_px or {})
    diam = np.tile([2.0 * float(r.get("left") or 10.0), 2.0 * float(r.get("right") or 10.0)], T)
    side = np.tile(np.array(["left", "right"], dtype=object), T)
    kwargs = {
        "name": "pillar discs" + gain_suffix(gain), "features": {"side": side}, "size": diam,
        "face_color": "transparent", "border_color": np.tile([[1.0, 0.5, 0.05, 1.0], [0.12, 0.47, 0.71, 1.0]], (T, 1)),
        "border_width": 0.08, "border_width_is_relative": True, "symbol": "disc",
        "scale": spatial_scale(pixel_size_um, 3), "out_of_slice_display": False,
        "metadata": with_meta({}, role="pillar_discs", pixel_size_um=pixel_size_um, fps=fps, display_gain=float(gain)),
    }
    return data, kwargs, "points"


def frame_points_data(positions_px, ids, name: str, color: str, role: str, reference_frame: int = 0,
                      gain: float = 1, pixel_size_um=None, fps=None, size: float = 5) -> LayerData:
    """Points layer with one point per node and frame ([frame, y, x] px) that shows the current
    frame's positions (model nodes), the motion × ``gain``."""
    pos = magnified(positions_px, reference_frame, gain)
    T, N = pos.shape[:2]
    data = np.column_stack([np.repeat(np.arange(T), N), pos.reshape(T * N, 2)])
    kwargs = {
        "name": name + gain_suffix(gain), "features": {"id": np.tile(np.asarray(ids, int), T)}, "size": size,
        "face_color": color, "border_color": "white", "border_width": 0.1, "symbol": "disc",
        "scale": spatial_scale(pixel_size_um, 3), "out_of_slice_display": False,
        "metadata": with_meta({}, role=role, pixel_size_um=pixel_size_um, fps=fps, display_gain=float(gain),
                              reference_frame=int(reference_frame)),
    }
    return data, kwargs, "points"


def tracks_from_layer(data, features=None, metadata=None, scale=None) -> Tracks:
    """A core :class:`Tracks` from napari Tracks layer data ``[id, t, y, x]``.

    fps, µm/px, axis and reference frame come from the plugin metadata (µm/px falls back to
    the layer scale); row/col/quality from the features when present. Every track must cover
    every frame (as the tidy tracks CSV requires).
    """
    arr = np.asarray(data, float)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise InputError(f"Only 2-D tracks ([id, t, y, x]) can be saved as a tracks CSV; got columns {arr.shape}.")
    sub = eht_meta(metadata)
    fps, px = physical_from_layer(metadata, scale)
    if not fps:
        raise MetadataError("The tracks layer has no frame rate; set fps in Setup (or the layer metadata 'eht_vp').")
    if not px:
        raise MetadataError("The tracks layer has no pixel size; set µm/px in Setup or the layer scale.")
    ids = arr[:, 0].astype(int)
    frames = np.rint(arr[:, 1]).astype(int)
    uid = np.unique(ids)
    t0 = frames.min()
    T = int(frames.max() - t0) + 1
    pos = np.full((T, uid.size, 2), np.nan)
    j = np.searchsorted(uid, ids)
    pos[frames - t0, j] = arr[:, 2:4]
    if np.isnan(pos).any():
        raise InputError("Some tracks do not cover every frame; the tracks CSV needs every particle in every frame.")
    ref = int(sub.get("reference_frame", 0) or 0) - int(t0)
    gain = float(sub.get("display_gain", 1) or 1)
    if gain != 1:  # drawn magnified: back to the true positions
        rest = pos[ref]
        pos = rest + (pos - rest) / gain

    def per_track(name, default, dtype):
        if features is None or name not in features or len(features[name]) != arr.shape[0]:
            return np.full(uid.size, default, dtype=dtype)
        out = np.full(uid.size, default, dtype=dtype)
        out[j] = np.asarray(features[name], dtype=dtype)
        return out

    return Tracks(
        positions_px=pos, track_id=uid, row=per_track("row", -1, int), col=per_track("col", -1, int),
        fps=fps, pixel_size_um=px, axis_yx=np.asarray(sub.get("axis_yx", (0.0, 1.0)), float),
        reference_frame=ref, quality=per_track("quality", 1.0, float),
    )


# -- points CSV ---------------------------------------------------------------------------------
POINT_BASE_COLUMNS = ("point", "y_px", "x_px", "y_um", "x_um")


def points_table(data, features=None, pixel_size_um=None) -> dict[str, np.ndarray]:
    """Columns of the points CSV: ``point, [frame,] y_px, x_px, y_um, x_um`` + features."""
    arr = np.asarray(data, float)
    arr = arr.reshape(-1, arr.shape[-1] if arr.ndim == 2 else 2)
    n = arr.shape[0]
    px = float(pixel_size_um) if pixel_size_um else np.nan
    out: dict[str, np.ndarray] = {"point": np.arange(n)}
    if arr.shape[1] >= 3:
        out["frame"] = arr[:, -3]
    out["y_px"], out["x_px"] = arr[:, -2], arr[:, -1]
    out["y_um"], out["x_um"] = arr[:, -2] * px, arr[:, -1] * px
    if features is not None:
        for k in features:
            if k in out:
                continue
            v = np.asarray(features[k])
            if len(v) == n:
                out[str(k)] = v
    return out


def unwrap(layer):
    """The layer behind napari's plugin proxy (widgets get their viewer, and its layers,
    through ``PublicOnlyProxy`` objects, a new one at every access)."""
    return getattr(layer, "__wrapped__", layer)


def same_layer(a, b) -> bool:
    """Whether ``a`` and ``b`` are the same layer (proxied or not)."""
    return a is not None and b is not None and unwrap(a) is unwrap(b)


def role_of(layer) -> str | None:
    """The plugin role of a napari layer ("roi", "pillars", "particles", "tracks", ...)."""
    return eht_meta(getattr(layer, "metadata", None)).get("role")


def run_from_layer(layer):
    """The :class:`~napari_eht_vp.core.rundir.RunData` behind a tracks layer.

    The Track widget keeps the in-memory run (with the user's particle edits) in the layer
    metadata; a layer opened from a run folder carries ``run_dir``; any other tracks layer
    becomes a run without force or pillars.
    """
    from ..core.rundir import RunData, read_run

    sub = eht_meta(layer.metadata)
    run = sub.get("run")
    if isinstance(run, RunData):
        return run
    if sub.get("run_dir") and Path(sub["run_dir"], "tracks.csv").is_file():
        return read_run(sub["run_dir"])
    tracks = tracks_from_layer(layer.data, layer.features, layer.metadata, layer.scale)
    summary = {"fps": tracks.fps, "pixel_size_um": tracks.pixel_size_um, "axis_yx": tracks.axis_yx.tolist(),
               "reference_frame": int(tracks.reference_frame)}
    return RunData(path=None, tracks=tracks, force=None, summary=summary)
