"""Reading and writing recordings as (T, Y, X) frame stacks with physical metadata.

Supported inputs
----------------
* **TIFF stacks**: multi-page TIFF, ImageJ hyperstacks, OME-TIFF (via :mod:`tifffile`).
  Uncompressed contiguous files are memory-mapped (``tifffile.memmap``); compressed or
  non-contiguous files are read lazily page by page (:class:`LazyFrames`).
* **A folder of single-frame TIFFs** (``0000.TIF``, ``ex1_0001.TIF``, …), sorted naturally
  (``frame_9.tif`` before ``frame_10.tif``), read lazily one file per frame.
* **Nikon ND2** (``nd2``, extra ``nd2``) and **Zeiss CZI** (``pylibCZIrw``, extra ``czi``),
  decoded frame by frame; a missing library raises
  :class:`~napari_eht_vp.core.errors.MissingExtraError` naming the extra to install.
* **AVI / MP4 / MOV / MKV** via OpenCV (``cv2.VideoCapture``). Videos whose decoded size
  is at most :data:`VIDEO_IN_MEMORY_BYTES` are decoded once, sequentially, into memory
  (exact, no seeking); larger ones are decoded lazily on ``__getitem__`` by seeking, with a
  small frame cache.

The dtype of the stored pixels (uint8 / uint16 / float32 …) is kept. Colour frames are
converted to gray (ITU-R BT.601 luma) with a :class:`ColorConversionWarning`.

Physical metadata
-----------------
``fps`` (frames/s) and ``pixel_size_um`` (µm/px) are taken, in that order of preference, from

* ImageJ metadata: ``finterval`` (time per frame, in ``tunit``, default s) or else ImageJ's
  ``fps`` (its animation rate; ImageJ sets it from AVI files); pixel size from the TIFF
  ``XResolution`` tag (pixels per unit) and the ImageJ ``unit`` (``micron``, ``µm``, ``um``,
  ``\\u00B5m``, ``mm``, ``nm``, ``cm``, ``m``, ``inch``),
* OME-XML: ``Pixels@TimeIncrement`` (+ ``TimeIncrementUnit``), or the mean spacing of the
  planes' ``DeltaT``; ``Pixels@PhysicalSizeX`` (+ ``PhysicalSizeXUnit``),
* a plain TIFF's ``XResolution`` only when ``ResolutionUnit`` is centimetre (inch-based
  resolutions are display DPI in practice and are ignored),
* ND2: the frames' acquisition time stamps, the XY calibration (:mod:`.nikon`); CZI: the
  XML metadata's T interval and scaling (:mod:`.zeiss`),
* the container frame rate of AVI/MP4 files.

Nothing is guessed: a missing quantity is ``None`` and its name is listed in
``metadata["missing"]``. :meth:`Video.require_fps` / :meth:`Video.require_pixel_size`
raise :class:`~napari_eht_vp.core.errors.MetadataError` naming the CLI flag to pass.

Modules: :mod:`.container` (``Video``, ``LazyFrames``), :mod:`.tiff`, :mod:`.folder`,
:mod:`.opencv`, :mod:`.nikon`, :mod:`.zeiss` (one per backend; :mod:`.planes`: what the
microscope formats share), :mod:`.writer` (``write_tiff``); :func:`read_video` here
dispatches on the path.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from ..errors import MetadataError, MissingExtraError, VideoReadError
from ..errors import ShortReadWarning, TimeAxisWarning
from .container import (TIFF_EXTENSIONS, VIDEO_EXTENSIONS, ColorConversionWarning, LazyFrames, Video, natural_sort_key,
                        unit_to_um)
from .folder import read_folder
from .nikon import ND2_EXTENSIONS, is_nd2_magic, nd2_planes, read_nd2
from .opencv import VIDEO_IN_MEMORY_BYTES, read_opencv
from .tiff import is_tiff_magic, read_tiff, tiff_planes
from .writer import write_tiff
from .zeiss import CZI_EXTENSIONS, czi_planes, is_czi_magic, read_czi

__all__ = [
    "Video",
    "LazyFrames",
    "ColorConversionWarning",
    "TimeAxisWarning",
    "ShortReadWarning",
    "read_video",
    "try_read_video",
    "stack_planes",
    "missing_extra",
    "write_tiff",
    "natural_sort_key",
    "unit_to_um",
    "TIFF_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "ND2_EXTENSIONS",
    "CZI_EXTENSIONS",
    "RECORDING_EXTENSIONS",
    "VIDEO_IN_MEMORY_BYTES",
]


#: every file name ending :func:`read_video` recognises
RECORDING_EXTENSIONS = TIFF_EXTENSIONS + VIDEO_EXTENSIONS + ND2_EXTENSIONS + CZI_EXTENSIONS


def read_video(path, *, channel: int | None = None, z: int | None = None,
               time_axis: str | None = None, position: int | None = None) -> Video:
    """Read a recording as a (T, Y, X) :class:`Video`.

    Parameters
    ----------
    path : TIFF / OME-TIFF / ImageJ hyperstack file, folder of single-frame TIFFs, Nikon ND2 or
        Zeiss CZI file, or an AVI/MP4/MOV/MKV video.
    channel, z : for multi-channel / multi-plane (4-D, 5-D) stacks, the channel index
        (C axis) and z-plane index (Z axis) to analyse.
    position : for multi-position ND2 (XY multipoint, P axis) and multi-scene CZI files, the
        position / scene index to analyse.
    time_axis : the axis letter of a TIFF to read as time when the file labels none (e.g.
        ``"C"`` for an ImageJ stack written without axes, which tifffile labels CYX). Without
        it such a stack is read as time only when it has more than 4 planes and a frame
        interval (with a :class:`TimeAxisWarning`).

    Raises
    ------
    VideoReadError : no frames, a single frame (motion needs ≥ 2), a 4-D/5-D stack without
        ``channel=`` / ``z=``, truncated/corrupt files, unknown formats.
    MissingExtraError : (a VideoReadError) an ND2/CZI file without its optional reader library.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise VideoReadError(p, "no such file or folder.", "Check the path.")
    name = p.name.lower()
    microscope = p.is_file() and (name.endswith(ND2_EXTENSIONS + CZI_EXTENSIONS) or is_nd2_magic(p) or is_czi_magic(p))
    if position is not None and not microscope:
        raise VideoReadError(p, "position= applies to multi-position ND2 and multi-scene CZI files.",
                             "Leave it unset.", param="position")
    if microscope and time_axis is not None:
        raise VideoReadError(p, "time_axis= applies to TIFF stacks; ND2 and CZI files label their time axis.",
                             "Leave it unset.", param="time_axis")
    if p.is_dir():
        if time_axis is not None:
            raise VideoReadError(p, "time_axis= applies to TIFF stacks, not to a folder of frames.", "Leave it unset.")
        video = read_folder(p, channel, z)
    else:
        if name.endswith(TIFF_EXTENSIONS) or is_tiff_magic(p):
            video = read_tiff(p, channel, z, time_axis)
        elif name.endswith(ND2_EXTENSIONS) or is_nd2_magic(p):
            video = read_nd2(p, channel, z, position)
        elif name.endswith(CZI_EXTENSIONS) or is_czi_magic(p):
            video = read_czi(p, channel, z, position)
        elif name.endswith(VIDEO_EXTENSIONS):
            if channel is not None or z is not None or time_axis is not None:
                raise VideoReadError(p, "channel= / z= / time_axis= apply to TIFF stacks only.",
                                     "Leave them unset for videos.")
            video = read_opencv(p)
        else:
            raise VideoReadError(p, f"unknown recording format '{p.suffix or p.name}'.",
                                 "Supported: TIFF/OME-TIFF stacks, a folder of TIFF frames, Nikon ND2, Zeiss CZI, "
                                 "AVI/MP4/MOV/MKV videos.")
    if video.n_frames == 0:
        raise VideoReadError(p, "the recording contains no frames.", "Choose a file that contains the recording.")
    if video.n_frames < 2:
        raise VideoReadError(p, "the recording holds a single frame; motion analysis needs at least 2 frames.",
                             "Open the whole recording.")
    if len(video.shape) != 3:
        raise VideoReadError(p, f"expected (T, Y, X) frames, got shape {video.shape}.", "Export a gray time series.")
    return video


def stack_planes(path) -> dict[str, int]:
    """The channel / z-plane (/ position) counts of a multi-channel / multi-plane (4-D, 5-D)
    recording that :func:`read_video` needs ``channel=`` / ``z=`` / ``position=`` for, e.g.
    ``{"channel": 2, "z": 3}``: TIFF stacks, ND2 (positions) and CZI (scenes as ``position``);
    empty for every other recording or one that cannot be opened."""
    p = Path(path)
    if not p.is_file():
        return {}
    name = p.name.lower()
    if name.endswith(ND2_EXTENSIONS) or is_nd2_magic(p):
        return nd2_planes(p)
    if name.endswith(CZI_EXTENSIONS) or is_czi_magic(p):
        return czi_planes(p)
    if name.endswith(TIFF_EXTENSIONS) or is_tiff_magic(p):
        return tiff_planes(p)
    return {}


def try_read_video(path, *, channel: int | None = None, z: int | None = None,
                   position: int | None = None) -> Video | None:
    """Like :func:`read_video` but returns None for files it cannot handle (napari readers),
    including ND2/CZI files whose optional reader library is missing (see
    :func:`missing_extra` to tell the user which extra to install). ``channel`` / ``z``: the
    / ``position``: the plane of a 4-D/5-D stack (see :func:`stack_planes`)."""
    try:
        p = Path(path)
        if p.is_file() and not (p.name.lower().endswith(RECORDING_EXTENSIONS) or is_tiff_magic(p)
                                or is_nd2_magic(p) or is_czi_magic(p)):
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ColorConversionWarning)
            return read_video(p, channel=channel, z=z, position=position)
    except (VideoReadError, MetadataError, OSError, ValueError, RuntimeError):
        return None


def missing_extra(path) -> MissingExtraError | None:
    """The :class:`MissingExtraError` reading ``path`` would raise (an ND2/CZI file whose reader
    library is not installed), or None. Cheap: looks at the file's first bytes only."""
    from .planes import import_extra

    p = Path(path)
    if not p.is_file():
        return None
    try:
        if is_nd2_magic(p):
            import_extra("nd2", "nd2", p, "Nikon ND2")
        elif is_czi_magic(p):
            import_extra("pylibCZIrw.czi", "czi", p, "Zeiss CZI")
    except MissingExtraError as exc:
        return exc
    return None
