"""Fixtures for the napari plugin tests (run under ``xvfb-run -a``)."""

import os
import shutil

import numpy as np
import pytest

try:  # napari registers make_napari_viewer itself; fall back to its test-support module
    import napari.utils._testsupport  # noqa: F401
except ImportError:  # pragma: no cover
    pass


def pytest_collection_modifyitems(config, items):
    """GUI tests need a display: skip them with a clear reason when there is none."""
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    skip = pytest.mark.skip(reason="no display: run the napari tests under `xvfb-run -a python -m pytest tests/napari`")
    for item in items:
        names = getattr(item, "fixturenames", ())
        if {"make_napari_viewer", "qtbot", "qapp"} & set(names) or item.get_closest_marker("gui"):
            item.add_marker(skip)


@pytest.fixture
def textured_movie():
    """(frames (T, Y, X) uint16, shift_px (T, 2)): a textured image translated by a known
    sub-pixel amount per frame (for reader/writer and widget plumbing tests)."""
    from scipy import ndimage as ndi

    rng = np.random.default_rng(1)
    base = ndi.gaussian_filter(rng.random((80, 120)), 2.0)
    base = (base - base.min()) / np.ptp(base)
    T = 6
    shifts = np.stack([0.3 * np.sin(np.arange(T)), 0.5 * np.arange(T) / T], axis=1)
    frames = np.stack([ndi.shift(base, s, order=3, mode="nearest") for s in shifts])
    return (frames * 4000 + 500).astype(np.uint16), shifts
