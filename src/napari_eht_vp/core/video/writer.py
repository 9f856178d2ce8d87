"""Writing (T, Y, X) frames as an ImageJ-compatible TIFF stack (fps and µm/px in its metadata)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from .container import Video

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
            raise InputError(f"write_tiff: fps must be > 0, got {fps}.", param="fps")
        metadata["finterval"] = 1.0 / float(fps)
        metadata["fps"] = float(fps)
    if pixel_size_um is not None:
        if not pixel_size_um > 0:
            raise InputError(f"write_tiff: pixel_size_um must be > 0, got {pixel_size_um}.", param="pixel_size_um")
        metadata["unit"] = "um"
        kwargs["resolution"] = (1.0 / float(pixel_size_um), 1.0 / float(pixel_size_um))
    with atomic_path(path) as tmp:
        tifffile.imwrite(tmp, data, imagej=True, metadata=metadata, **data_kwargs, **kwargs)
    return Path(path)
