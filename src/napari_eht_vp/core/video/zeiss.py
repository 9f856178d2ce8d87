"""Zeiss ZEN CZI recordings through ZEISS's ``pylibCZIrw`` (libCZI; optional extra ``czi``).

Each frame is composed on demand from the file's subblocks (``CziReader.read`` of one
T / Z / C plane of one scene, full resolution), never the whole file. Axes: ``T``, ``Z``,
``C``, scenes ``S`` (chosen with ``position=``); other CZI dimensions (rotation, illumination,
phase, view, block) of length > 1 are refused. Colour pixel types (Bgr24 / Bgr48 / Bgr96Float)
are converted to gray.

Physical metadata, from the document's XML metadata:

* ``pixel_size_um``: ``Metadata/Scaling/Items/Distance[@Id='X']/Value`` (metres per pixel in
  ZEN's files, the ZISRAW convention; × 10⁶).
* ``fps``: 1 / ``Metadata/Information/Image/Dimensions/T/Positions/Interval/Increment``
  (seconds; the field Bio-Formats reads as the time increment). ZEN also stores per-frame
  time stamps in a ``TimeStamps`` attachment, which ``pylibCZIrw`` does not expose: a file
  without the interval element has no frame rate here and needs it given (fps).
"""

from __future__ import annotations

import threading
import weakref
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..errors import VideoReadError
from .container import ColorConversionWarning, LazyFrames, Video, file_head, to_gray
from .planes import import_extra, planes_to_choose, read_opened, select_planes

CZI_EXTENSIONS = (".czi",)
_PIXEL_DTYPES = {"Gray8": (np.uint8, False), "Gray16": (np.uint16, False), "Gray32Float": (np.float32, False),
                 "Bgr24": (np.uint8, True), "Bgr48": (np.uint16, True), "Bgr96Float": (np.float32, True)}


def is_czi_magic(path: Path) -> bool:
    """True when the file starts with a ZISRAW file header segment."""
    return file_head(path, 10) == b"ZISRAWFILE"


def czi_planes(path: Path) -> dict[str, int]:
    """The channel / z-plane / scene counts :func:`read_czi` needs a choice for (see
    :func:`.planes.planes_to_choose`; scenes are ``position``); empty when the file cannot be opened."""
    try:
        from pylibCZIrw import czi

        with czi.open_czi(str(path)) as reader:
            sizes = {k: int(hi - lo) for k, (lo, hi) in reader.total_bounding_box_no_pyramid.items()
                     if k not in ("X", "Y")}
            sizes["P"] = len(reader.scenes_bounding_rectangle_no_pyramid or {}) or 1
        return planes_to_choose(sizes)
    except Exception:  # noqa: BLE001 - no library or not a readable CZI: nothing to choose
        return {}


def read_czi(path: Path, channel: int | None = None, z: int | None = None, position: int | None = None) -> Video:
    czi = import_extra("pylibCZIrw.czi", "czi", path, "Zeiss CZI")
    if not is_czi_magic(path):
        raise VideoReadError(path, "not a CZI file (no ZISRAW header).", "Choose the .czi file written by ZEN.")
    try:
        reader = czi.CziReader(str(path))
    except Exception as exc:  # libCZI raises RuntimeError for broken files
        raise VideoReadError(path, f"not a readable CZI file ({type(exc).__name__}: {exc}).",
                             "Check that the file is complete (copy it again) or export it from ZEN as OME-TIFF.") from exc
    return read_opened(path, reader, lambda: _read_open(path, reader, channel, z, position), "CZI",
                       "Copy the file again, or export it from ZEN as OME-TIFF.")


def _read_open(path: Path, reader, channel, z, position) -> Video:
    box = reader.total_bounding_box_no_pyramid
    sizes = {k: int(hi - lo) for k, (lo, hi) in box.items() if k not in ("X", "Y")}
    scenes = dict(reader.scenes_bounding_rectangle_no_pyramid or {})
    planes = {"T": sizes.pop("T", 1)}
    if len(scenes) > 1:
        planes["P"] = len(scenes)
    planes.update(sizes)
    sel = select_planes(path, planes, channel=channel, z=z, position=position, position_word="scene")
    scene_ids = sorted(scenes)
    scene = scene_ids[sel["P"]] if scene_ids else None
    rect = scenes[scene] if scene is not None else reader.total_bounding_rectangle_no_pyramid
    c = sel["C"] + int(box.get("C", (0, 1))[0])
    ptype = reader.get_channel_pixel_type(c)
    if ptype not in _PIXEL_DTYPES:
        raise VideoReadError(path, f"channel {sel['C']} has the pixel type {ptype}, which is not supported.",
                             "Export the recording from ZEN as a gray (8/16-bit) OME-TIFF.")
    dtype, colour = _PIXEL_DTYPES[ptype]
    t0, z0 = int(box["T"][0]), int(box["Z"][0]) + sel["Z"]
    n_t = planes["T"]
    md: dict = {"format": "czi", "axes_in_file": {**planes, "Y": int(rect.h), "X": int(rect.w)},
                "selected": {k: v for k, v in sel.items() if k in planes}, "pixel_type": ptype,
                "scene": scene, "axes": "TYX", "storage": "lazy-czi", "metadata_source": {}}
    roi = (int(rect.x), int(rect.y), int(rect.w), int(rect.h))
    lock = threading.Lock()

    def getter(t: int) -> np.ndarray:
        with lock:
            a = reader.read(roi=roi, plane={"T": t0 + t, "Z": z0, "C": c}, scene=scene)
        a = np.asarray(a)
        if colour:
            return to_gray(a[..., 2::-1])  # BGR -> RGB -> luma
        return a[..., 0] if a.ndim == 3 else a

    data = LazyFrames(n_t, (int(rect.h), int(rect.w)), dtype, getter, description=str(path))
    weakref.finalize(data, reader.close)  # the file stays open as long as its frames
    if colour:
        warnings.warn(f"{path}: colour frames ({ptype}) converted to gray (BT.601 luma).", ColorConversionWarning,
                      stacklevel=4)
        md["converted_from"] = ptype
    fps, px = _xml_metadata(path, reader.raw_metadata, md)
    return Video(data=data, fps=fps, pixel_size_um=px, path=str(path), metadata=md)


def _number(el) -> float | None:
    if el is None or el.text is None:
        return None
    try:
        v = float(el.text.strip())
    except ValueError:
        return None
    return v if np.isfinite(v) and v > 0 else None


def _xml_metadata(path, xml: str, md: dict) -> tuple[float | None, float | None]:
    """(fps, µm/px) from the CZI document's XML metadata (see the module docstring)."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        md["xml_error"] = f"unparsable CZI metadata ({exc})"
        return None, None
    meta = root.find("Metadata") if root.tag == "ImageDocument" else root.find("ImageDocument/Metadata")
    if meta is None:
        return None, None
    px = None
    for dist in meta.findall("Scaling/Items/Distance"):
        value = _number(dist.find("Value"))
        md[f"czi_scaling_{dist.get('Id', '?').lower()}_m"] = value
        if dist.get("Id") == "X" and value is not None:
            px = value * 1e6
            md["metadata_source"]["pixel_size_um"] = "CZI Scaling Distance X (m)"
    fps = None
    inc = _number(meta.find("Information/Image/Dimensions/T/Positions/Interval/Increment"))
    if inc is not None:
        fps = 1.0 / inc
        md["frame_interval_s"] = {"median": inc, "source": "CZI T interval increment"}
        md["metadata_source"]["fps"] = "CZI T interval increment (s)"
    return fps, px
