"""Nikon NIS-Elements ND2 recordings through the ``nd2`` library (optional extra ``nd2``).

Frames are decoded one at a time (``ND2File.read_frame``; uncompressed files are memory-mapped
by ``nd2``), never the whole file. Axes: ``T`` (time loop), ``P`` (XY positions / multipoint),
``Z`` (z-stack), ``C`` (channels) and ``S`` (RGB components: converted to gray); one P / Z / C
index is chosen with ``position=`` / ``z=`` / ``channel=``.

Physical metadata:

* ``fps``: 1 / the median interval of the selected frames' acquisition times (``nd2``'s
  per-frame ``Time [s]``, from the file's ``AcqTimesCache``); without time stamps, the time
  loop's requested period (``periodMs``) when it is > 0 ("no delay" loops have none).
* ``pixel_size_um``: the XY calibration (``voxel_size().x``, µm/px) when NIS marks it as
  calibrated; an uncalibrated file has none (``nd2`` reports 1.0 there, which is not used).
"""

from __future__ import annotations

import threading
import weakref
import warnings
from pathlib import Path

import numpy as np

from ..errors import VideoReadError
from .container import ColorConversionWarning, LazyFrames, Video, file_head, to_gray
from .planes import fps_from_times, import_extra, planes_to_choose, read_opened, select_planes

ND2_EXTENSIONS = (".nd2",)
_FRAME_AXES = ("C", "Y", "X", "S")


def is_nd2_magic(path: Path) -> bool:
    """True when the file starts like an ND2 file (modern chunk magic or legacy JPEG 2000)."""
    return file_head(path, 4) in (b"\xda\xce\xbe\x0a", b"\x00\x00\x00\x0c")


def nd2_planes(path: Path) -> dict[str, int]:
    """The channel / z-plane / position counts :func:`read_nd2` needs a choice for (see
    :func:`.planes.planes_to_choose`); empty when the file cannot be opened."""
    try:
        import nd2

        with nd2.ND2File(str(path)) as f:
            return planes_to_choose({k: int(v) for k, v in f.sizes.items() if k not in ("Y", "X", "S")})
    except Exception:  # noqa: BLE001 - no library or not a readable ND2: nothing to choose
        return {}


def read_nd2(path: Path, channel: int | None = None, z: int | None = None, position: int | None = None) -> Video:
    nd2 = import_extra("nd2", "nd2", path, "Nikon ND2")
    try:
        f = nd2.ND2File(str(path))
    except Exception as exc:  # nd2 raises ValueError / OSError / struct errors for broken files
        raise VideoReadError(path, f"not a readable ND2 file ({type(exc).__name__}: {exc}).",
                             "Check that the file is complete (copy it again) or export it from NIS-Elements "
                             "as a TIFF stack.") from exc
    return read_opened(path, f, lambda: _read_open(path, f, channel, z, position), "ND2",
                       "Copy the file again, or export it from NIS-Elements as a TIFF stack.")


def _read_open(path: Path, f, channel, z, position) -> Video:
    sizes = {k: int(v) for k, v in f.sizes.items()}
    outer = {k: v for k, v in sizes.items() if k not in _FRAME_AXES}
    planes = dict(outer)
    if "C" in sizes:
        planes["C"] = sizes["C"]
    if "T" not in outer:
        raise VideoReadError(path, f"the ND2 file has no time loop (axes {sizes}): it is not a time series.",
                             "Record the contraction as a time-lapse (NIS-Elements ND acquisition with a time loop).")
    sel = select_planes(path, planes, channel=channel, z=z, position=position)
    md: dict = {"format": "nd2", "axes_in_file": "".join(sizes), "shape_in_file": [sizes[k] for k in sizes],
                "nd2_version": ".".join(str(v) for v in f.version), "metadata_source": {},
                "selected": {k: v for k, v in sel.items() if k in planes}, "axes": "TYX"}

    # sequence index (the file's frame counter) of each time point of the selected P / Z
    seq_of_t: dict[int, int] = {}
    for seq, idx in enumerate(f.loop_indices):
        if all(idx.get(a, 0) == sel.get(a, 0) for a in ("P", "Z")):
            seq_of_t.setdefault(int(idx.get("T", 0)), seq)
    n_t = outer["T"]
    seqs = [seq_of_t[t] for t in range(n_t) if t in seq_of_t]
    if len(seqs) != n_t:
        raise VideoReadError(path, f"the file announces {n_t} time points but only {len(seqs)} are indexed.",
                             "Export the recording from NIS-Elements again.")

    ny, nx = sizes["Y"], sizes["X"]
    rgb = "S" in sizes
    frame_axes = [a for a in _FRAME_AXES if a in sizes]
    key = tuple(sel["C"] if a == "C" else slice(None) for a in frame_axes)
    lock = threading.Lock()

    def getter(t: int) -> np.ndarray:
        with lock:
            frame = np.asarray(f.read_frame(seqs[t]))
        frame = frame.reshape([sizes[a] for a in frame_axes])[key]
        return to_gray(frame) if rgb else np.array(frame)

    data = LazyFrames(n_t, (ny, nx), f.dtype, getter, description=str(path))
    weakref.finalize(data, f.close)  # the file stays open as long as its frames
    md["storage"] = "lazy-nd2"
    if rgb:
        warnings.warn(f"{path}: RGB frames converted to gray (BT.601 luma).", ColorConversionWarning, stacklevel=4)
        md["converted_from"] = "rgb"

    fps = _fps(path, f, seqs, md)
    px = _pixel_size(f, md)
    return Video(data=data, fps=fps, pixel_size_um=px, path=str(path), metadata=md)


def _fps(path, f, seqs, md) -> float | None:
    times = None
    try:
        records = f.events(orient="records")
        by_index = {int(r["Index"]): float(r["Time [s]"]) for r in records
                    if "Index" in r and "Time [s]" in r and np.isfinite(r.get("Index", np.nan))}
        if all(s in by_index for s in seqs):
            times = [by_index[s] for s in seqs]
    except Exception:  # legacy files have no event table
        times = None
    if times is not None:
        fps = fps_from_times(path, times, "ND2 frame time stamps", md)
        if fps is not None:
            md["metadata_source"]["fps"] = "ND2 frame time stamps"
            return fps
    for loop in f.experiment:
        if loop.type == "TimeLoop":
            period = float(loop.parameters.periodMs)
        elif loop.type == "NETimeLoop" and loop.parameters.periods:
            period = float(loop.parameters.periods[0].periodMs)
        else:
            continue
        if period > 0:
            md["metadata_source"]["fps"] = "ND2 time loop period (requested, no time stamps)"
            return 1000.0 / period
    return None


def _pixel_size(f, md) -> float | None:
    try:
        vol = f.metadata.channels[0].volume
        calibrated = bool(vol.axesCalibrated[0])
        px = float(vol.axesCalibration[0])
    except Exception:
        return None
    md["nd2_calibrated"] = calibrated
    if calibrated and np.isfinite(px) and px > 0:
        md["metadata_source"]["pixel_size_um"] = "ND2 XY calibration"
        return px
    return None
