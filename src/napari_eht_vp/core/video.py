"""Reading and writing recordings as (T, Y, X) frame stacks with physical metadata.

Supported inputs
----------------
* **TIFF stacks**: multi-page TIFF, ImageJ hyperstacks, OME-TIFF (via :mod:`tifffile`).
  Uncompressed contiguous files are memory-mapped (``tifffile.memmap``); compressed or
  non-contiguous files are read lazily page by page (:class:`LazyFrames`).
* **A folder of single-frame TIFFs** (``0000.TIF``, ``ex1_0001.TIF``, …), sorted naturally
  (``frame_9.tif`` before ``frame_10.tif``), read lazily one file per frame.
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
* the container frame rate of AVI/MP4 files.

Nothing is guessed: a missing quantity is ``None`` and its name is listed in
``metadata["missing"]``. :meth:`Video.require_fps` / :meth:`Video.require_pixel_size`
raise :class:`~napari_eht_vp.core.errors.MetadataError` naming the CLI flag to pass.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
import tempfile
import threading
import warnings
import xml.etree.ElementTree as ET
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .errors import InputError, MetadataError, VideoReadError

__all__ = [
    "Video",
    "LazyFrames",
    "ColorConversionWarning",
    "read_video",
    "try_read_video",
    "write_tiff",
    "natural_sort_key",
    "unit_to_um",
    "TIFF_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "VIDEO_IN_MEMORY_BYTES",
]

TIFF_EXTENSIONS = (".tif", ".tiff", ".ome.tif", ".ome.tiff", ".btf", ".tf8")
VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".wmv")
#: AVI/MP4 recordings up to this decoded size (bytes) are decoded fully into memory.
VIDEO_IN_MEMORY_BYTES = 1 << 30

_UNIT_TO_UM = {
    "um": 1.0, "µm": 1.0, "μm": 1.0, "micron": 1.0, "microns": 1.0, "micrometer": 1.0,
    "micrometre": 1.0, "\\u00b5m": 1.0, "u": 1.0,
    "nm": 1e-3, "nanometer": 1e-3, "nanometre": 1e-3,
    "mm": 1e3, "millimeter": 1e3, "millimetre": 1e3,
    "cm": 1e4, "centimeter": 1e4, "centimetre": 1e4,
    "m": 1e6, "meter": 1e6, "metre": 1e6,
    "inch": 25400.0, "in": 25400.0,
    "pm": 1e-6, "å": 1e-4, "angstrom": 1e-4,
}

_TIME_UNIT_TO_S = {
    "s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0,
    "ms": 1e-3, "msec": 1e-3, "millisecond": 1e-3,
    "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "microsecond": 1e-6,
    "ns": 1e-9, "min": 60.0, "minute": 60.0, "h": 3600.0, "hour": 3600.0,
}


class ColorConversionWarning(UserWarning):
    """Colour (RGB/RGBA) frames were converted to gray."""


def unit_to_um(unit: str | None) -> float | None:
    """Length of one ``unit`` in µm (``'micron'`` → 1, ``'mm'`` → 1000), or None if unknown.

    Accepts the spellings found in ImageJ/OME files: ``micron``, ``µm`` (micro sign or Greek
    mu), ``um``, the escaped ``\\u00B5m``, ``nm``, ``mm``, ``cm``, ``m``, ``inch``.
    """
    if unit is None:
        return None
    u = str(unit).strip().lower().replace("\u00b5", "µ").replace("\u03bc", "µ")
    if u.startswith("\\u00b5"):
        u = "µ" + u[6:]
    return _UNIT_TO_UM.get(u)


def natural_sort_key(name: str) -> tuple:
    """Sort key splitting digit runs into integers: ``frame_9`` < ``frame_10``."""
    parts = re.split(r"(\d+)", str(name).lower())
    return tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts if p != "")


def _to_gray(frame: np.ndarray) -> np.ndarray:
    """(Y, X, 3|4) colour → (Y, X) gray (BT.601 luma), dtype kept."""
    rgb = frame[..., :3].astype(np.float32)
    g = rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114
    if np.issubdtype(frame.dtype, np.integer):
        info = np.iinfo(frame.dtype)
        return np.clip(np.rint(g), info.min, info.max).astype(frame.dtype)
    return g.astype(frame.dtype)


# ----------------------------------------------------------------------------------------
# lazy frame container
# ----------------------------------------------------------------------------------------
class LazyFrames:
    """A read-only (T, Y, X) array-like that decodes frames on demand.

    ``getter(i)`` returns frame ``i`` as a (Y, X) array of ``dtype``. Indexing follows numpy
    (``lf[i]``, ``lf[a:b]``, ``lf[i, y0:y1, x0:x1]``, fancy index on the first axis);
    ``np.asarray(lf)`` reads everything. The last ``cache_size`` decoded frames are cached
    (thread-safe).
    """

    def __init__(self, n_frames: int, frame_shape, dtype, getter: Callable[[int], np.ndarray],
                 cache_size: int = 8, description: str = ""):
        self._n = int(n_frames)
        self._frame_shape = tuple(int(s) for s in frame_shape)
        self.dtype = np.dtype(dtype)
        self._getter = getter
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cache_size = int(cache_size)
        self._lock = threading.Lock()
        self.description = description

    @property
    def shape(self) -> tuple:
        return (self._n, *self._frame_shape)

    @property
    def ndim(self) -> int:
        return 1 + len(self._frame_shape)

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    @property
    def nbytes(self) -> int:
        return self.size * self.dtype.itemsize

    def __len__(self) -> int:
        return self._n

    def _frame(self, i: int) -> np.ndarray:
        i = int(i)
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(f"frame index {i} out of range for {self._n} frames")
        with self._lock:
            hit = self._cache.get(i)
            if hit is not None:
                self._cache.move_to_end(i)
                return hit
        arr = np.asarray(self._getter(i))
        if arr.shape != self._frame_shape:
            raise VideoReadError(self.description or "video", f"frame {i} has shape {arr.shape}, "
                                 f"expected {self._frame_shape} like the first frame.",
                                 "All frames of a recording must have the same size.")
        if arr.dtype != self.dtype:
            arr = arr.astype(self.dtype)
        arr.setflags(write=False)
        with self._lock:
            self._cache[i] = arr
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return arr

    def __getitem__(self, key):
        if not isinstance(key, tuple):
            key = (key,)
        first, rest = key[0], key[1:]
        if isinstance(first, (int, np.integer)):
            return self._frame(int(first))[rest] if rest else self._frame(int(first))
        if first is Ellipsis:
            first, rest = slice(None), (Ellipsis, *rest)
        idx = np.arange(self._n)[first]
        out = np.empty((len(idx), *self._frame_shape), dtype=self.dtype)
        for k, i in enumerate(idx):
            out[k] = self._frame(int(i))
        return out[(slice(None), *rest)] if rest else out

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out.astype(dtype) if dtype is not None else out

    def __iter__(self):
        for i in range(self._n):
            yield self._frame(i)

    def __repr__(self) -> str:
        return f"LazyFrames(shape={self.shape}, dtype={self.dtype}{', ' + self.description if self.description else ''})"


class _GrayFrames(LazyFrames):
    """Colour (T, Y, X, C) array-like → gray (T, Y, X), converted per frame."""

    def __init__(self, color, description=""):
        self._color = color
        super().__init__(color.shape[0], color.shape[1:3], color.dtype,
                         lambda i: _to_gray(np.asarray(color[i])), description=description)


# ----------------------------------------------------------------------------------------
# Video
# ----------------------------------------------------------------------------------------
@dataclasses.dataclass
class Video:
    """A recording: frames (T, Y, X) plus physical metadata.

    Attributes
    ----------
    data : (T, Y, X) array-like (numpy array, ``numpy.memmap`` or :class:`LazyFrames`), the
        stored dtype kept.
    fps : frame rate (frames/s) or None when unknown.
    pixel_size_um : pixel size (µm/px) or None when unknown.
    path : source file/folder, None for in-memory data.
    metadata : everything else read from the file; ``metadata["missing"]`` lists the
        quantities (``"fps"``, ``"pixel_size_um"``) the file does not carry.
    """

    data: Any
    fps: float | None = None
    pixel_size_um: float | None = None
    path: str | None = None
    metadata: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.fps is not None:
            self.fps = float(self.fps)
            if not np.isfinite(self.fps) or self.fps <= 0:
                raise MetadataError(f"fps must be a positive number of frames per second, got {self.fps}.")
        if self.pixel_size_um is not None:
            self.pixel_size_um = float(self.pixel_size_um)
            if not np.isfinite(self.pixel_size_um) or self.pixel_size_um <= 0:
                raise MetadataError(f"pixel_size_um must be a positive number of µm per pixel, got {self.pixel_size_um}.")
        self.metadata = dict(self.metadata or {})
        self.metadata["missing"] = [
            name for name, v in (("fps", self.fps), ("pixel_size_um", self.pixel_size_um)) if v is None
        ]

    # -- shape -----------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Number of frames T."""
        return int(self.data.shape[0])

    @property
    def shape(self) -> tuple:
        """(T, Y, X)."""
        return tuple(int(s) for s in self.data.shape)

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.data.dtype)

    @property
    def duration_s(self) -> float | None:
        """Recording length T / fps (s), None without fps."""
        return None if self.fps is None else self.n_frames / self.fps

    @property
    def time_s(self) -> np.ndarray | None:
        """Frame times (s), None without fps."""
        return None if self.fps is None else np.arange(self.n_frames) / self.fps

    def __len__(self) -> int:
        return self.n_frames

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as a (Y, X) float32 array (raw intensities, not rescaled)."""
        n = self.n_frames
        if not -n <= int(i) < n:
            raise IndexError(f"frame {i} out of range: the recording has {n} frames (0…{n - 1}).")
        return np.asarray(self.data[int(i)], dtype=np.float32)

    # -- metadata --------------------------------------------------------------------
    def _require(self, value: float | None, what: str, flag: str, widget_field: str) -> float:
        if value is None:
            raise MetadataError(
                f"{self.path or 'the recording'}: the {what} is not stored in the file. "
                f"Pass it explicitly: {flag} on the command line (or the {widget_field} field in the widget)."
            )
        return value

    def require_fps(self) -> float:
        """The frame rate (frames/s); raises MetadataError naming ``--fps`` if unknown."""
        return self._require(self.fps, "frame rate", "--fps FRAMES_PER_SECOND", "fps")

    def require_pixel_size(self) -> float:
        """The pixel size (µm/px); raises MetadataError naming ``--pixel-size`` if unknown."""
        return self._require(self.pixel_size_um, "pixel size", "--pixel-size UM_PER_PIXEL", "pixel size")

    def with_metadata(self, fps: float | None = None, pixel_size_um: float | None = None) -> "Video":
        """A copy with ``fps`` (frames/s) and/or ``pixel_size_um`` (µm/px) overridden (None keeps)."""
        md = dict(self.metadata)
        src = dict(md.get("metadata_source", {}))
        if fps is not None:
            src["fps"] = "user"
        if pixel_size_um is not None:
            src["pixel_size_um"] = "user"
        md["metadata_source"] = src
        return Video(
            data=self.data,
            fps=self.fps if fps is None else fps,
            pixel_size_um=self.pixel_size_um if pixel_size_um is None else pixel_size_um,
            path=self.path,
            metadata=md,
        )

    @classmethod
    def from_array(cls, frames, fps: float | None = None, pixel_size_um: float | None = None) -> "Video":
        """Wrap an in-memory (T, Y, X) array (or a (Y, X) image → T = 1)."""
        data = frames if hasattr(frames, "shape") and hasattr(frames, "dtype") else np.asarray(frames)
        if data.ndim == 2:
            data = np.asarray(data)[None]
        if data.ndim != 3:
            raise VideoReadError("<array>", f"expected a (T, Y, X) array, got shape {tuple(data.shape)}.",
                                 "Select one channel / z-plane before wrapping the frames.")
        return cls(data=data, fps=fps, pixel_size_um=pixel_size_um, path=None,
                   metadata={"format": "array", "metadata_source": {
                       **({"fps": "user"} if fps is not None else {}),
                       **({"pixel_size_um": "user"} if pixel_size_um is not None else {})}})

    def __repr__(self) -> str:
        return (f"Video(shape={self.shape}, dtype={self.dtype}, fps={self.fps}, "
                f"pixel_size_um={self.pixel_size_um}, path={self.path!r})")


# ----------------------------------------------------------------------------------------
# TIFF
# ----------------------------------------------------------------------------------------
def _imagej_fps(ij: dict) -> float | None:
    """Frame rate (frames/s) from ImageJ metadata: ``finterval`` in ``tunit`` (default s),
    else ImageJ's ``fps`` (its animation rate, which ImageJ sets from AVI files)."""
    fi = ij.get("finterval")
    tunit = str(ij.get("tunit", "sec") or "sec").strip().lower().replace("μ", "µ")
    f = _TIME_UNIT_TO_S.get(tunit)
    try:
        if fi is not None and float(fi) > 0 and f is not None:
            return 1.0 / (float(fi) * f)
    except (TypeError, ValueError):
        pass
    fps = ij.get("fps")
    try:
        if fps is not None and float(fps) > 0:
            return float(fps)
    except (TypeError, ValueError):
        pass
    return None


def _resolution_px_per_unit(page) -> float | None:
    tag = page.tags.get("XResolution")
    if tag is None:
        return None
    v = tag.value
    try:
        num, den = (v if isinstance(v, tuple) else (v, 1))
        r = float(num) / float(den)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return r if np.isfinite(r) and r > 0 else None


def _ome_metadata(xml: str) -> dict:
    """fps / pixel size (+ raw fields) from OME-XML of the first image."""
    out: dict = {}
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        out["ome_error"] = f"unparsable OME-XML ({exc})"
        return out
    pixels = None
    for el in root.iter():
        if el.tag.split("}")[-1] == "Pixels":
            pixels = el
            break
    if pixels is None:
        return out
    a = pixels.attrib
    if "PhysicalSizeX" in a:
        unit = a.get("PhysicalSizeXUnit", "µm")
        f = unit_to_um(unit)
        try:
            val = float(a["PhysicalSizeX"])
        except ValueError:
            val = None
        out["ome_physical_size_x"] = a["PhysicalSizeX"]
        out["ome_physical_size_x_unit"] = unit
        if f is not None and val is not None and val > 0:
            out["pixel_size_um"] = val * f
        if "PhysicalSizeY" in a:
            out["ome_physical_size_y"] = a["PhysicalSizeY"]
    if "TimeIncrement" in a:
        unit = a.get("TimeIncrementUnit", "s")
        f = _TIME_UNIT_TO_S.get(unit.strip().lower().replace("μ", "µ"))
        try:
            val = float(a["TimeIncrement"])
        except ValueError:
            val = None
        out["ome_time_increment"] = a["TimeIncrement"]
        out["ome_time_increment_unit"] = unit
        if f is not None and val is not None and val > 0:
            out["fps"] = 1.0 / (val * f)
    if "fps" not in out:
        # fall back on the planes' DeltaT (mean spacing of distinct time points)
        times = {}
        for el in pixels:
            if el.tag.split("}")[-1] == "Plane" and "DeltaT" in el.attrib:
                try:
                    t_idx = int(el.attrib.get("TheT", 0))
                    f = _TIME_UNIT_TO_S.get(el.attrib.get("DeltaTUnit", "s").strip().lower())
                    if f is not None:
                        times.setdefault(t_idx, float(el.attrib["DeltaT"]) * f)
                except ValueError:
                    continue
        if len(times) >= 2:
            ts = np.array([times[k] for k in sorted(times)])
            dt = float(np.mean(np.diff(ts)))
            if dt > 0:
                out["fps"] = 1.0 / dt
                out["fps_from"] = "OME Plane DeltaT"
    return out


def _check_tiff_integrity(path: Path, tif, series) -> None:
    """Raise VideoReadError when pages are missing or point beyond the end of the file."""
    size = path.stat().st_size
    ij = tif.imagej_metadata or {}
    if tif.is_imagej and ij.get("images") and int(ij["images"]) > len(tif.pages):
        # ImageJ writes only the first IFD of big stacks: the images follow contiguously
        p0 = tif.pages[0]
        offs = getattr(p0, "dataoffsets", ()) or ()
        frame_bytes = int(np.prod(p0.shape)) * np.dtype(p0.dtype).itemsize if p0.dtype is not None else 0
        end = (int(offs[0]) + int(ij["images"]) * frame_bytes) if offs and frame_bytes else size + 1
        if end <= size and p0.is_contiguous:
            return
        raise VideoReadError(path, f"the file is truncated or corrupt: its ImageJ header announces {ij['images']} "
                             f"images but only {len(tif.pages)} could be read.",
                             "Re-export the recording from the acquisition software or ImageJ (File > Save As > Tiff).")
    for page in series.pages:
        if page is None:
            raise VideoReadError(path, "the file is truncated or corrupt: some image pages are missing.",
                                 "Re-export the recording (e.g. ImageJ File > Save As > Tiff).")
        offs = getattr(page, "dataoffsets", ()) or ()
        cnts = getattr(page, "databytecounts", ()) or ()
        if offs and cnts:
            end = max(int(o) + int(c) for o, c in zip(offs, cnts))
            if end > size:
                raise VideoReadError(path, f"the file is truncated: image data ends at byte {end} but the file has "
                                     f"only {size} bytes (an interrupted copy or save?).",
                                     "Copy or export the recording again.")


def _read_tiff(path: Path, channel: int | None, z: int | None) -> Video:
    import tifffile

    logger = logging.getLogger("tifffile")
    old_level = logger.level
    logger.setLevel(logging.CRITICAL)  # truncated files: we raise our own error instead of logging
    try:
        try:
            tif = tifffile.TiffFile(str(path))
        except Exception as exc:  # tifffile.TiffFileError, struct errors, ...
            raise VideoReadError(path, f"not a readable TIFF file ({type(exc).__name__}: {exc}).",
                                 "Check that the file is a complete TIFF (re-export it), or convert it to TIFF.") from exc
        try:
            return _read_tiff_open(path, tif, channel, z)
        except VideoReadError:
            raise
        except Exception as exc:
            raise VideoReadError(path, f"the TIFF file is corrupt or truncated ({type(exc).__name__}: {exc}).",
                                 "Re-export the recording (e.g. ImageJ File > Save As > Tiff).") from exc
        finally:
            tif.close()
    finally:
        logger.setLevel(old_level)


def _read_tiff_open(path: Path, tif, channel, z) -> Video:
    import tifffile

    if not tif.series or len(tif.pages) == 0:
        raise VideoReadError(path, "the TIFF file contains no images.", "Choose a file that contains the recording.")
    series = tif.series[0]
    _check_tiff_integrity(path, tif, series)
    axes = series.axes
    shape = tuple(series.shape)
    md: dict = {"format": "tiff", "axes_in_file": axes, "shape_in_file": list(shape), "metadata_source": {},
                "n_series": len(tif.series)}
    fps = px = None

    # ---- metadata -------------------------------------------------------------------
    page0 = tif.pages[0]
    if tif.is_imagej:
        ij = tif.imagej_metadata or {}
        md["format"] = "imagej-tiff"
        md["imagej"] = {k: v for k, v in ij.items() if isinstance(v, (int, float, str, bool))}
        fps = _imagej_fps(ij)
        if fps is not None:
            md["metadata_source"]["fps"] = "ImageJ finterval" if ij.get("finterval") else "ImageJ fps"
        unit = ij.get("unit")
        r = _resolution_px_per_unit(page0)
        f = unit_to_um(unit)
        if r is not None and f is not None:
            px = f / r
            md["metadata_source"]["pixel_size_um"] = f"ImageJ resolution ({unit})"
        elif unit is not None and f is None:
            md["unknown_unit"] = str(unit)
    if tif.is_ome and tif.ome_metadata:
        md["format"] = "ome-tiff"
        ome = _ome_metadata(tif.ome_metadata)
        md["ome"] = {k: v for k, v in ome.items() if k not in ("fps", "pixel_size_um")}
        if fps is None and ome.get("fps") is not None:
            fps = ome["fps"]
            md["metadata_source"]["fps"] = ome.get("fps_from", "OME TimeIncrement")
        if px is None and ome.get("pixel_size_um") is not None:
            px = ome["pixel_size_um"]
            md["metadata_source"]["pixel_size_um"] = "OME PhysicalSizeX"
    if px is None and not tif.is_imagej:
        ru = page0.tags.get("ResolutionUnit")
        r = _resolution_px_per_unit(page0)
        if ru is not None and int(ru.value) == 3 and r is not None:  # centimetre
            px = 1e4 / r
            md["metadata_source"]["pixel_size_um"] = "TIFF resolution (cm)"

    # ---- axes ------------------------------------------------------------------------
    page_ndim = len(series.keyframe.shape)
    page_axes = axes[len(axes) - page_ndim:]
    outer_axes = axes[: len(axes) - page_ndim]
    outer_shape = shape[: len(axes) - page_ndim]
    color = "S" in page_axes and shape[axes.index("S")] in (3, 4)
    if "S" in page_axes and not color:
        raise VideoReadError(path, f"frames have {shape[axes.index('S')]} samples per pixel (axes {axes}); "
                             "only gray or RGB(A) frames are supported.", "Export a single-channel recording.")
    if page_axes.replace("S", "") != "YX":
        raise VideoReadError(path, f"unsupported page layout (axes {axes}).", "Export the recording as a plain TIFF stack.")

    # select channel / z
    sel: dict[str, int] = {}
    for name, value, letter in (("channel", channel, "C"), ("z", z, "Z")):
        if value is None:
            continue
        if letter not in outer_axes:
            raise VideoReadError(path, f"{name}={value} was given but the file has no {letter} axis (axes {axes}).",
                                 f"Leave {name} unset.")
        n = outer_shape[outer_axes.index(letter)]
        if not -n <= int(value) < n:
            raise VideoReadError(path, f"{name}={value} is out of range: the {letter} axis has {n} entries (0…{n - 1}).",
                                 f"Pass {name}= between 0 and {n - 1}.")
        sel[letter] = int(value) % n
    remaining = [(a, s) for a, s in zip(outer_axes, outer_shape) if a not in sel and s > 1]
    if len(remaining) == 0:
        raise VideoReadError(path, f"the file holds a single frame (axes {axes}, shape {shape}); "
                             "motion analysis needs at least 2 frames.", "Open the whole recording (a multi-page TIFF or a folder of frames).")
    if len(remaining) > 1:
        found = "".join(a for a, _ in remaining) + "YX"
        hints = []
        for a, s in remaining:
            if a == "C":
                hints.append(f"channel= (0…{s - 1})")
            elif a == "Z":
                hints.append(f"z= (0…{s - 1})")
        hint = " and ".join(hints) if hints else "a single time axis"
        raise VideoReadError(path, f"the file is a {len(remaining) + 2}-D stack with axes {found} "
                             f"(shape {tuple(s for _, s in remaining)} + frame); a recording must be (T, Y, X).",
                             f"Pick one plane with {hint} (CLI: --channel / --z), or export a single time series.")
    t_axis, n_t = remaining[0]
    if t_axis == "C":
        raise VideoReadError(path, f"the only non-image axis is a channel axis (axes {axes}); there is no time axis.",
                             "Open a time series; a multi-channel image with a single time point cannot be tracked.")
    if t_axis != "T":
        md["time_axis_from"] = t_axis  # e.g. 'Z' or 'I': a plain stack interpreted as time
    md["axes"] = "TYX"

    # index of the outer position of frame t
    def outer_index(t: int) -> tuple:
        idx = []
        for a, s in zip(outer_axes, outer_shape):
            if a in sel:
                idx.append(sel[a])
            elif a == t_axis:
                idx.append(t)
            else:
                idx.append(0)
        return tuple(idx)

    ny, nx = shape[axes.index("Y")], shape[axes.index("X")]
    dtype = series.dtype
    data = None
    try:
        mm = tifffile.memmap(str(path), series=0, mode="r")
        if tuple(mm.shape) == shape:
            key = tuple(slice(None) if a == t_axis else (sel.get(a, 0)) for a in outer_axes)
            data = mm[key]
            md["storage"] = "memmap"
    except Exception:
        data = None
    if data is None:
        reader = _TiffPageReader(path)

        def getter(t: int, _outer=outer_shape):
            i = int(np.ravel_multi_index(outer_index(t), _outer)) if _outer else 0
            return reader.read(i)

        frame_shape = (ny, nx, shape[axes.index("S")]) if color else (ny, nx)
        data = LazyFrames(n_t, frame_shape, dtype, getter, description=str(path))
        md["storage"] = "lazy-pages"
    if color:
        warnings.warn(f"{path}: RGB frames converted to gray (BT.601 luma); analyse a single-channel "
                      "recording to avoid this.", ColorConversionWarning, stacklevel=3)
        data = _GrayFrames(data, description=str(path))
        md["converted_from"] = "rgb"
    return Video(data=data, fps=fps, pixel_size_um=px, path=str(path), metadata=md)


class _TiffPageReader:
    """Decodes pages of the first series of a TIFF on demand through one open handle.

    The handle is opened on first use and kept (re-opening per frame would re-parse the
    IFD chain: O(T) per frame); access is serialised by a lock (tifffile handles are not
    thread-safe).
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._tif = None
        self._pages = None
        self._lock = threading.Lock()

    def read(self, i: int) -> np.ndarray:
        import tifffile

        with self._lock:
            if self._tif is None:
                self._tif = tifffile.TiffFile(str(self.path))
                self._pages = list(self._tif.series[0].pages)
            page = self._pages[i] if 0 <= i < len(self._pages) else None
            if page is None:
                raise VideoReadError(self.path, f"image {i} is missing from the file (truncated?).",
                                     "Re-export the recording.")
            try:
                return page.asarray()
            except Exception as exc:
                raise VideoReadError(self.path, f"image {i} cannot be decoded ({type(exc).__name__}: {exc}).",
                                     "The file is corrupt; re-export the recording.") from exc

    def close(self):
        with self._lock:
            if self._tif is not None:
                self._tif.close()
                self._tif = None
                self._pages = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def __getstate__(self):  # picklable (e.g. for process pools): reopen lazily
        return {"path": self.path}

    def __setstate__(self, state):
        self.__init__(state["path"])


# ----------------------------------------------------------------------------------------
# folder of single-frame TIFFs
# ----------------------------------------------------------------------------------------
def _read_folder(path: Path, channel, z) -> Video:
    import tifffile

    files = sorted((p for p in path.iterdir() if p.is_file() and not p.name.startswith(".")
                    and p.name.lower().endswith((".tif", ".tiff"))), key=lambda p: natural_sort_key(p.name))
    if not files:
        raise VideoReadError(path, "the folder contains no TIFF frames (*.tif / *.tiff).",
                             "Choose the folder holding the single-frame TIFFs, or a video file.")
    if len(files) == 1:
        return _read_tiff(files[0], channel, z)
    if channel is not None or z is not None:
        raise VideoReadError(path, "channel= / z= apply to multi-dimensional TIFF stacks, not to a folder of "
                             "single-frame TIFFs.", "Leave them unset, or export one channel / plane per folder.")
    first = _read_tiff_single(files[0])
    color = first.ndim == 3 and first.shape[-1] in (3, 4)
    if first.ndim != 2 and not color:
        raise VideoReadError(files[0], f"a frame in a folder must be a single 2-D image, got shape {first.shape}.",
                             "Save one frame per file, or open a multi-page TIFF instead of the folder.")

    def getter(i: int):
        return _read_tiff_single(files[i])

    data = LazyFrames(len(files), first.shape, first.dtype, getter, description=str(path))
    md: dict = {"format": "tiff-folder", "files": [f.name for f in files], "storage": "lazy-files",
                "metadata_source": {}}
    fps = px = None
    try:
        with tifffile.TiffFile(str(files[0])) as tif:
            if tif.is_imagej:
                ij = tif.imagej_metadata or {}
                fps = _imagej_fps(ij)
                r, f = _resolution_px_per_unit(tif.pages[0]), unit_to_um(ij.get("unit"))
                if r is not None and f is not None:
                    px = f / r
                    md["metadata_source"]["pixel_size_um"] = "ImageJ resolution of the first frame"
                if fps is not None:
                    md["metadata_source"]["fps"] = "ImageJ metadata of the first frame"
            elif tif.is_ome and tif.ome_metadata:
                ome = _ome_metadata(tif.ome_metadata)
                px = ome.get("pixel_size_um")
                if px is not None:
                    md["metadata_source"]["pixel_size_um"] = "OME PhysicalSizeX of the first frame"
    except Exception:
        pass
    if color:
        warnings.warn(f"{path}: RGB frames converted to gray (BT.601 luma).", ColorConversionWarning, stacklevel=3)
        data = _GrayFrames(data, description=str(path))
        md["converted_from"] = "rgb"
    return Video(data=data, fps=fps, pixel_size_um=px, path=str(path), metadata=md)


def _read_tiff_single(file: Path) -> np.ndarray:
    import tifffile

    try:
        arr = tifffile.imread(str(file))
    except Exception as exc:
        raise VideoReadError(file, f"cannot read this frame ({type(exc).__name__}: {exc}).",
                             "Replace or remove the corrupt frame file.") from exc
    arr = np.squeeze(arr)
    return arr


# ----------------------------------------------------------------------------------------
# AVI / MP4 (OpenCV)
# ----------------------------------------------------------------------------------------
def _read_cv2(path: Path) -> Video:
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise VideoReadError(path, "OpenCV cannot open this video (unknown codec or corrupt file).",
                             "Convert it to a TIFF stack (e.g. ImageJ/Fiji) or an MJPG/H.264 AVI/MP4.")
    try:
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n_hint = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        md: dict = {"format": "video", "container": path.suffix.lower().lstrip("."),
                    "fourcc": _fourcc(cap.get(cv2.CAP_PROP_FOURCC)), "metadata_source": {}}
        ok, first = cap.read()
        if not ok or first is None:
            raise VideoReadError(path, "the video contains no decodable frames.",
                                 "Check the file (it may be empty or truncated) or convert it to a TIFF stack.")
        is_color = _looks_colored(first)
        est_bytes = max(n_hint, 1) * first.shape[0] * first.shape[1] * first.dtype.itemsize
        if est_bytes <= VIDEO_IN_MEMORY_BYTES or n_hint <= 0:
            frames = [_cv_gray(first)]
            while True:
                ok, fr = cap.read()
                if not ok or fr is None:
                    break
                frames.append(_cv_gray(fr))
            data = np.stack(frames)
            md["storage"] = "memory"
        else:
            data = _LazyCapture(path, n_hint, (h or first.shape[0], w or first.shape[1]), first.dtype)
            md["storage"] = "lazy-seek"
    finally:
        cap.release()
    if data.shape[0] < 2:
        raise VideoReadError(path, f"the video holds {data.shape[0]} frame(s); motion analysis needs at least 2.",
                             "Open the complete recording.")
    if is_color:
        warnings.warn(f"{path}: colour video converted to gray (BT.601 luma).", ColorConversionWarning, stacklevel=3)
        md["converted_from"] = "bgr"
    if fps > 0 and np.isfinite(fps):
        md["metadata_source"]["fps"] = "container frame rate"
    else:
        fps = None
    return Video(data=data, fps=fps, pixel_size_um=None, path=str(path), metadata=md)


def _looks_colored(frame: np.ndarray) -> bool:
    """True if a decoded BGR frame has real colour, not just codec chroma noise.

    Lossy codecs (MJPG, H.264 with chroma subsampling) decode gray content with small
    channel differences; colour means the 99th percentile of the channel spread exceeds 3 %
    of the full scale.
    """
    if frame.ndim != 3 or frame.shape[2] < 3:
        return False
    f = frame[..., :3].astype(np.float32)
    spread = f.max(axis=2) - f.min(axis=2)
    full = float(np.iinfo(frame.dtype).max) if np.issubdtype(frame.dtype, np.integer) else 1.0
    return float(np.percentile(spread, 99)) > 0.03 * full


def _fourcc(value) -> str:
    v = int(value or 0)
    return "".join(chr((v >> (8 * k)) & 0xFF) for k in range(4)).strip("\x00")


def _cv_gray(frame: np.ndarray) -> np.ndarray:
    import cv2

    if frame.ndim == 2:
        return frame
    if frame.shape[2] == 1:
        return frame[..., 0]
    return cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)


class _LazyCapture(LazyFrames):
    """Large AVI/MP4: decode frame i on demand by seeking (sequential reads need no seek)."""

    def __init__(self, path: Path, n: int, frame_shape, dtype):
        import cv2

        self._path = str(path)
        self._cap = cv2.VideoCapture(self._path)
        self._pos = 0
        self._cap_lock = threading.Lock()
        super().__init__(n, frame_shape, dtype, self._read, cache_size=16, description=str(path))

    def _read(self, i: int) -> np.ndarray:
        import cv2

        with self._cap_lock:
            if i != self._pos:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            ok, fr = self._cap.read()
            self._pos = i + 1
        if not ok or fr is None:
            raise VideoReadError(self._path, f"frame {i} cannot be decoded (truncated video?).",
                                 "Convert the recording to a TIFF stack.")
        return _cv_gray(fr)

    def __del__(self):
        try:
            self._cap.release()
        except Exception:
            pass


# ----------------------------------------------------------------------------------------
# public entry points
# ----------------------------------------------------------------------------------------
def _is_tiff_magic(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError:
        return False
    return head[:2] in (b"II", b"MM") and head[2:4] in (b"*\x00", b"\x00*", b"+\x00", b"\x00+")


def read_video(path, channel: int | None = None, z: int | None = None) -> Video:
    """Read a recording as a (T, Y, X) :class:`Video`.

    Parameters
    ----------
    path : TIFF / OME-TIFF / ImageJ hyperstack file, folder of single-frame TIFFs, or an
        AVI/MP4/MOV/MKV video.
    channel, z : for multi-channel / multi-plane (4-D, 5-D) stacks, the channel index
        (C axis) and z-plane index (Z axis) to analyse.

    Raises
    ------
    VideoReadError : no frames, a single frame (motion needs ≥ 2), a 4-D/5-D stack without
        ``channel=`` / ``z=``, truncated/corrupt files, unknown formats.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise VideoReadError(p, "no such file or folder.", "Check the path.")
    if p.is_dir():
        video = _read_folder(p, channel, z)
    else:
        name = p.name.lower()
        if name.endswith(TIFF_EXTENSIONS) or _is_tiff_magic(p):
            video = _read_tiff(p, channel, z)
        elif name.endswith(VIDEO_EXTENSIONS):
            if channel is not None or z is not None:
                raise VideoReadError(p, "channel= / z= apply to TIFF stacks only.", "Leave them unset for videos.")
            video = _read_cv2(p)
        else:
            raise VideoReadError(p, f"unknown recording format '{p.suffix or p.name}'.",
                                 "Supported: TIFF/OME-TIFF stacks, a folder of TIFF frames, AVI/MP4/MOV/MKV videos.")
    if video.n_frames == 0:
        raise VideoReadError(p, "the recording contains no frames.", "Choose a file that contains the recording.")
    if video.n_frames < 2:
        raise VideoReadError(p, "the recording holds a single frame; motion analysis needs at least 2 frames.",
                             "Open the whole recording.")
    if len(video.shape) != 3:
        raise VideoReadError(p, f"expected (T, Y, X) frames, got shape {video.shape}.", "Export a gray time series.")
    return video


def try_read_video(path) -> Video | None:
    """Like :func:`read_video` but returns None for files it cannot handle (napari readers)."""
    try:
        p = Path(path)
        if p.is_file() and not (p.name.lower().endswith(TIFF_EXTENSIONS + VIDEO_EXTENSIONS) or _is_tiff_magic(p)):
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ColorConversionWarning)
            return read_video(p)
    except (VideoReadError, MetadataError, OSError, ValueError, RuntimeError):
        return None


_IMAGEJ_DTYPES = (np.uint8, np.uint16, np.float32)


def _imagej_dtype(dtype: np.dtype, arr: np.ndarray | None) -> np.dtype:
    """The ImageJ-storable dtype for ``dtype`` (values of ``arr`` checked when given)."""
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return np.dtype(np.uint8)
    if dtype in _IMAGEJ_DTYPES:
        return dtype
    if np.issubdtype(dtype, np.integer):
        if arr is not None and arr.size and (arr.min() < 0 or arr.max() > 65535):
            raise InputError(f"write_tiff: {dtype} values outside 0…65535 cannot be stored in an ImageJ TIFF "
                             "(rescale to uint16 or convert to float32).")
        return np.dtype(np.uint16)
    if np.issubdtype(dtype, np.floating):
        return np.dtype(np.float32)
    raise InputError(f"write_tiff: dtype {dtype} cannot be stored in an ImageJ TIFF (use uint8, uint16 or float32).")


def _to_imagej(a: np.ndarray, dtype: np.dtype) -> np.ndarray:
    if a.dtype == dtype:
        return a
    if np.issubdtype(dtype, np.integer) and np.issubdtype(a.dtype, np.integer) and a.size:
        info = np.iinfo(dtype)
        if a.min() < info.min or a.max() > info.max:
            raise InputError(f"write_tiff: {a.dtype} values outside {info.min}…{info.max} cannot be stored as {dtype}.")
    return a.astype(dtype)


def write_tiff(path, frames, fps: float | None = None, pixel_size_um: float | None = None) -> Path:
    """Write (T, Y, X) frames as an ImageJ-compatible TIFF stack, atomically.

    Metadata: ``finterval`` = 1/fps (s), ``fps``, ``unit = 'um'`` and ``XResolution`` /
    ``YResolution`` = 1/pixel_size_um (px per µm), so ImageJ/Fiji and :func:`read_video`
    recover fps (frames/s) and pixel size (µm/px). ImageJ stores only uint8, uint16 and
    float32: other integer types are written as uint16 when their values fit, float64 as
    float32; anything else raises :class:`~napari_eht_vp.core.errors.InputError` (a
    ``ValueError``). Array-likes that are not numpy arrays (e.g. :class:`LazyFrames`, dask)
    are streamed frame by frame.
    """
    import tifffile

    if isinstance(frames, Video):
        fps = frames.fps if fps is None else fps
        pixel_size_um = frames.pixel_size_um if pixel_size_um is None else pixel_size_um
        frames = frames.data
    lazy = not isinstance(frames, np.ndarray) and hasattr(frames, "shape") and hasattr(frames, "dtype") \
        and len(frames.shape) == 3
    if lazy:
        # stream frame by frame (LazyFrames, dask, zarr, ...): never the whole stack in memory
        shape = tuple(int(v) for v in frames.shape)
        src_dtype = np.dtype(frames.dtype)
        out_dtype = _imagej_dtype(src_dtype, None)

        def pages():
            for i in range(shape[0]):
                yield _to_imagej(np.asarray(frames[i]), out_dtype)

        data, data_kwargs = pages(), {"shape": shape, "dtype": out_dtype}
    else:
        arr = np.asarray(frames)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3:
            raise InputError(f"write_tiff: expected (T, Y, X) frames, got shape {arr.shape}.")
        out_dtype = _imagej_dtype(arr.dtype, arr)
        data, data_kwargs = _to_imagej(arr, out_dtype), {}
    metadata: dict = {"axes": "TYX"}
    kwargs: dict = {}
    if fps is not None:
        if not fps > 0:
            raise InputError(f"write_tiff: fps must be > 0, got {fps}.")
        metadata["finterval"] = 1.0 / float(fps)
        metadata["fps"] = float(fps)
    if pixel_size_um is not None:
        if not pixel_size_um > 0:
            raise InputError(f"write_tiff: pixel_size_um must be > 0, got {pixel_size_um}.")
        metadata["unit"] = "um"
        kwargs["resolution"] = (1.0 / float(pixel_size_um), 1.0 / float(pixel_size_um))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        tifffile.imwrite(tmp, data, imagej=True, metadata=metadata, **data_kwargs, **kwargs)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
