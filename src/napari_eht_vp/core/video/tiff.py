"""TIFF stacks: multi-page TIFF, ImageJ hyperstacks and OME-TIFF (via :mod:`tifffile`).

Uncompressed contiguous files are memory-mapped (``tifffile.memmap``); compressed or
non-contiguous files are read lazily page by page. Metadata: ImageJ ``finterval``/``fps`` and
resolution + unit; OME ``TimeIncrement``/``DeltaT`` and ``PhysicalSizeX``; a plain TIFF's
resolution only when its unit is centimetre.
"""

from __future__ import annotations

import json
import logging
import threading
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..errors import TimeAxisWarning, VideoReadError
from .container import TIME_UNIT_TO_S, ColorConversionWarning, GrayFrames, LazyFrames, Video, file_head, unit_to_um

def imagej_fps(ij: dict) -> float | None:
    """Frame rate (frames/s) from ImageJ metadata: ``finterval`` in ``tunit`` (default s),
    else ImageJ's ``fps`` (its animation rate, which ImageJ sets from AVI files)."""
    fi = ij.get("finterval")
    tunit = str(ij.get("tunit", "sec") or "sec").strip().lower().replace("μ", "µ")
    f = TIME_UNIT_TO_S.get(tunit)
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


def resolution_px_per_unit(page) -> float | None:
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


def ome_metadata(xml: str) -> dict:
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
        f = TIME_UNIT_TO_S.get(unit.strip().lower().replace("μ", "µ"))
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
                    f = TIME_UNIT_TO_S.get(el.attrib.get("DeltaTUnit", "s").strip().lower())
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


def _announced_frames(tif, series) -> int | None:
    """Number of 2-D images the file says it holds (ImageJ ``images``, tifffile's shaped
    description, or the first series' shape), None when it says nothing."""
    ij = tif.imagej_metadata or {}
    if tif.is_imagej and ij.get("images"):
        return int(ij["images"])
    desc = getattr(tif.pages[0], "description", "") or ""
    if desc.startswith("{") and '"shape"' in desc:
        try:
            shape = json.loads(desc)["shape"]
            page = tif.pages[0]
            return int(np.prod(shape[: len(shape) - len(page.shape)]))
        except (ValueError, KeyError, TypeError, IndexError):
            pass
    return None


def _check_tiff_integrity(path: Path, tif, series, truncated_log: list) -> None:
    """Raise VideoReadError naming how many frames are readable when the file is truncated:
    fewer images than announced, image data beyond the end of the file, or a broken IFD chain
    (``truncated_log``: tifffile's log messages about invalid offsets)."""
    size = path.stat().st_size
    announced = _announced_frames(tif, series)
    p0 = tif.pages[0]
    frame_bytes = int(np.prod(p0.shape)) * np.dtype(p0.dtype).itemsize if p0.dtype is not None else 0
    offs = getattr(p0, "dataoffsets", ()) or ()
    if announced is not None and announced > len(tif.pages) and p0.is_contiguous and offs and frame_bytes:
        # one IFD, then every image contiguously (ImageJ big stacks, tifffile's shaped files)
        readable = max(0, min(announced, (size - int(offs[0])) // frame_bytes))
    else:
        readable = 0
        for page in tif.pages:
            o = getattr(page, "dataoffsets", ()) or ()
            c = getattr(page, "databytecounts", ()) or ()
            if o and c and max(int(x) + int(y) for x, y in zip(o, c)) > size:
                break
            readable += 1
    broken_chain = bool(truncated_log)
    if (announced is not None and readable < announced) or readable < len(tif.pages) or broken_chain:
        of = f" of the {announced} it announces" if announced is not None else ""
        more = "" if announced is not None else " (its chain of image headers is broken after that)"
        raise VideoReadError(path, f"the file is truncated: only {readable} frame(s){of} are readable{more}; the "
                             f"file has {size} bytes (an interrupted copy or save?).",
                             "Copy or export the recording again (e.g. ImageJ File > Save As > Tiff).")


class _LogCollector(logging.Handler):
    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        msg = record.getMessage()
        if "offset" in msg or "truncat" in msg or "corrupt" in msg:
            self.messages.append(msg)


def tiff_planes(path) -> dict[str, int]:
    """The planes of a TIFF stack that must be chosen to read it as (T, Y, X): ``{"channel": n_C,
    "z": n_Z}`` for the C / Z axes of more than one plane beside a time axis (e.g. axes TCZYX), empty
    for a plain stack, a file whose only axis of several planes may be time (CYX), or one that
    tifffile cannot open. Cheap: reads the series' axes only."""
    import tifffile

    try:
        with tifffile.TiffFile(str(path)) as tif:
            series = tif.series[0]
            axes, shape = series.axes, tuple(series.shape)
            n_page = len(series.keyframe.shape)
    except Exception:  # noqa: BLE001 - not a TIFF it can read: nothing to choose
        return {}
    outer = [(a, s) for a, s in zip(axes[: len(axes) - n_page], shape[: len(axes) - n_page]) if s > 1]
    if not any(a not in "CZ" for a, _ in outer):  # no other axis to be time: C or Z is read as time
        return {}
    return {name: s for letter, name in (("C", "channel"), ("Z", "z")) for a, s in outer if a == letter}


def read_tiff(path: Path, channel: int | None, z: int | None, time_axis: str | None = None) -> Video:
    import tifffile

    logger = logging.getLogger("tifffile")
    old_level, old_propagate = logger.level, logger.propagate
    collector = _LogCollector()
    logger.addHandler(collector)  # truncated files: we raise our own error instead of logging
    logger.propagate = False
    logger.setLevel(logging.WARNING)
    try:
        try:
            tif = tifffile.TiffFile(str(path))
        except Exception as exc:  # tifffile.TiffFileError, struct errors, ...
            raise VideoReadError(path, f"not a readable TIFF file ({type(exc).__name__}: {exc}).",
                                 "Check that the file is a complete TIFF (re-export it), or convert it to TIFF.") from exc
        try:
            return _read_tiff_open(path, tif, channel, z, time_axis, collector.messages)
        except VideoReadError:
            raise
        except Exception as exc:
            raise VideoReadError(path, f"the TIFF file is corrupt or truncated ({type(exc).__name__}: {exc}).",
                                 "Re-export the recording (e.g. ImageJ File > Save As > Tiff).") from exc
        finally:
            tif.close()
    finally:
        logger.removeHandler(collector)
        logger.setLevel(old_level)
        logger.propagate = old_propagate


def _read_tiff_open(path: Path, tif, channel, z, time_axis=None, log=None) -> Video:
    import tifffile

    if not tif.series or len(tif.pages) == 0:
        raise VideoReadError(path, "the TIFF file contains no images.", "Choose a file that contains the recording.")
    series = tif.series[0]
    _ = len(tif.pages)  # walk the IFD chain now (tifffile logs a broken one)
    _check_tiff_integrity(path, tif, series, log or [])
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
        fps = imagej_fps(ij)
        if fps is not None:
            md["metadata_source"]["fps"] = "ImageJ finterval" if ij.get("finterval") else "ImageJ fps"
        unit = ij.get("unit")
        r = resolution_px_per_unit(page0)
        f = unit_to_um(unit)
        if r is not None and f is not None:
            px = f / r
            md["metadata_source"]["pixel_size_um"] = f"ImageJ resolution ({unit})"
        elif unit is not None and f is None:
            md["unknown_unit"] = str(unit)
    if tif.is_ome and tif.ome_metadata:
        md["format"] = "ome-tiff"
        ome = ome_metadata(tif.ome_metadata)
        md["ome"] = {k: v for k, v in ome.items() if k not in ("fps", "pixel_size_um")}
        if fps is None and ome.get("fps") is not None:
            fps = ome["fps"]
            md["metadata_source"]["fps"] = ome.get("fps_from", "OME TimeIncrement")
        if px is None and ome.get("pixel_size_um") is not None:
            px = ome["pixel_size_um"]
            md["metadata_source"]["pixel_size_um"] = "OME PhysicalSizeX"
    if px is None and not tif.is_imagej:
        ru = page0.tags.get("ResolutionUnit")
        r = resolution_px_per_unit(page0)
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
    if time_axis is not None:
        time_axis = str(time_axis).strip().upper()
        if time_axis not in outer_axes:
            raise VideoReadError(path, f"time axis {time_axis!r} is not an axis of this file (axes {axes}; the "
                                 f"image axes {page_axes} cannot be time).",
                                 f"Give one of {sorted(set(outer_axes))} as time_axis, or leave it unset.",
                                 param="time_axis")
        if time_axis in sel:
            raise VideoReadError(path, f"axis {time_axis} is both the time axis and selected by channel=/z=.",
                                 "Leave the selection of that axis unset.")
    remaining = [(a, s) for a, s in zip(outer_axes, outer_shape) if a not in sel and s > 1]
    if len(remaining) == 0:
        raise VideoReadError(path, f"the file holds a single frame (axes {axes}, shape {shape}); "
                             "motion analysis needs at least 2 frames.", "Open the whole recording (a multi-page TIFF or a folder of frames).")
    if time_axis is not None and len(remaining) > 1:
        remaining = [(a, s) for a, s in remaining if a == time_axis] + [(a, s) for a, s in remaining if a != time_axis]
    if len(remaining) > 1:
        found = "".join(a for a, _ in remaining) + "YX"
        hints = []
        for a, s in remaining:
            if a == "C":
                hints.append(f"channel= (0…{s - 1})")
            elif a == "Z":
                hints.append(f"z= (0…{s - 1})")
        others = [a for a, _ in remaining if a not in ("C", "Z", "T", time_axis)]
        if others:
            hints.append(f"time_axis= one of {others}")
        hint = " and ".join(hints) if hints else "a single time axis"
        raise VideoReadError(path, f"the file is a {len(remaining) + 2}-D stack with axes {found} "
                             f"(shape {tuple(s for _, s in remaining)} + frame); a recording must be (T, Y, X).",
                             f"Pick one plane with {hint}, or export a single time series.",
                             param=tuple(p for a, p in (("C", "channel"), ("Z", "z")) if a in dict(remaining))
                             + (("time_axis",) if others else ()) or None)
    t_axis, n_t = remaining[0]
    if time_axis is not None and t_axis != time_axis:
        raise VideoReadError(path, f"axis {time_axis} has a single plane (axes {axes}, shape {shape}).",
                             f"Give time_axis={t_axis!r}, or leave it unset.", param="time_axis")
    if t_axis == "C" and time_axis != "C":
        interval = fps is not None
        if n_t > 4 and interval:
            warnings.warn(TimeAxisWarning(
                f"{path}: the file labels its {n_t} planes as channels (axes {axes}) but carries a frame "
                f"interval ({fps:g} frames/s): reading them as a time series. Give time_axis='C' to "
                "confirm (or export the stack with axes TYX).", param="time_axis"), stacklevel=4)
            md["time_axis_guessed"] = True
        else:
            raise VideoReadError(path, f"the only non-image axis is a channel axis with {n_t} planes (axes {axes}) "
                                 f"and the file holds no frame interval, so it is not known to be a time series.",
                                 "If the planes are frames, give time_axis='C' and the frame rate (fps); "
                                 "a multi-channel image with a single time point cannot be tracked.", param="time_axis")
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
        data = GrayFrames(data, description=str(path))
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


def is_tiff_magic(path: Path) -> bool:
    head = file_head(path, 4)
    return head[:2] in (b"II", b"MM") and head[2:4] in (b"*\x00", b"\x00*", b"+\x00", b"\x00+")
