"""napari-eht-vp: virtual-particle tracking, pillar force and a closed-loop mechanical
model for brightfield videos of engineered heart tissues.

The science lives in :mod:`napari_eht_vp.core` (no Qt, no napari); the napari plugin
(reader, writer, sample data, widgets) lives in :mod:`napari_eht_vp._napari`.
"""

try:
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("napari-eht-vp")
except Exception:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
