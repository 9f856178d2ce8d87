"""core.frames: frame access that keeps long memory-mapped recordings out of resident memory."""

import sys

import numpy as np
import pytest

from napari_eht_vp.core.checks import check_frames
from napari_eht_vp.core.frames import read_frame, release_pages
from napari_eht_vp.core.registration import CropRegistration

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")


def _rss_file_mb() -> float:
    """File-backed resident memory of this process (MB), from /proc/self/status."""
    for line in open("/proc/self/status"):
        if line.startswith("RssFile:"):
            return int(line.split()[1]) / 1024.0
    pytest.skip("no RssFile in /proc/self/status")


def _movie(tmp_path, T=48, shape=(512, 1024)):
    path = tmp_path / "movie.raw"
    data = np.random.default_rng(0).integers(1000, 3000, (T, *shape), dtype=np.uint16)  # textured, steady
    data.tofile(path)
    return path, data


@linux_only
def test_a_pass_over_a_memory_map_does_not_keep_the_file_resident(tmp_path):
    path, data = _movie(tmp_path)  # 48 MB
    mm = np.memmap(path, dtype=np.uint16, mode="r", shape=data.shape)
    before = _rss_file_mb()
    for t in range(data.shape[0]):
        a = read_frame(mm, t, (10, 500, 3, 1000))
        assert a.dtype == np.float32 and a.flags.c_contiguous
        np.testing.assert_array_equal(a, data[t, 10:500, 3:1000])
    grown = _rss_file_mb() - before
    # without releasing, every frame read stays resident: + 48 MB
    assert grown < 8.0, f"file-backed RSS grew by {grown:.1f} MB over a 48 MB pass"
    # released pages read back unchanged
    np.testing.assert_array_equal(read_frame(mm, 5), data[5])


@linux_only
def test_frame_checks_and_scattered_patches_do_not_keep_the_file_resident(tmp_path):
    path, data = _movie(tmp_path)
    mm = np.memmap(path, dtype=np.uint16, mode="r", shape=data.shape)
    reg = CropRegistration(np.asarray(data[0], float), [[100.0, 100.0], [400.0, 900.0]], 12.0, pad_px=8.0)
    reg(data[1])  # the compiled kernels loaded (their libraries are file-backed memory too)
    check_frames(data[:4])
    before = _rss_file_mb()
    check = check_frames(mm)
    assert len(check.good) == data.shape[0]
    grown = _rss_file_mb() - before
    assert grown < 4.0, f"check_frames: file-backed RSS grew by {grown:.1f} MB over a 48 MB recording"
    for t in range(1, data.shape[0]):
        reg(mm[t])
    grown = _rss_file_mb() - before
    assert grown < 8.0, f"CropRegistration: file-backed RSS grew by {grown:.1f} MB over a 48 MB pass"


def test_copy_on_write_and_plain_arrays_are_left_alone(tmp_path):
    path, data = _movie(tmp_path, T=4, shape=(64, 128))
    cow = np.memmap(path, dtype=np.uint16, mode="c", shape=data.shape)
    cow[2, 0, 0] = 9999  # a private change only this process sees
    assert not release_pages(cow[2])
    assert read_frame(cow, 2)[0, 0] == 9999 and read_frame(cow, 2)[0, 0] == 9999
    assert not release_pages(np.zeros((4, 4)))
    ro = np.memmap(path, dtype=np.uint16, mode="r", shape=data.shape)
    assert release_pages(ro[1]) and release_pages(ro[:, 3])  # a frame; a strided view
    np.testing.assert_array_equal(ro[1], data[1])


def test_read_frame_crops_subsamples_and_keeps_the_type_on_request():
    data = np.arange(4 * 9 * 11, dtype=np.uint16).reshape(4, 9, 11)
    a = read_frame(data, 2, (1, 8, 2, 10), dtype=np.float64, step=3)
    np.testing.assert_array_equal(a, data[2, 1:8:3, 2:10:3].astype(np.float64))
    assert a.dtype == np.float64 and a.flags.c_contiguous
    np.testing.assert_array_equal(read_frame(data, 1, step=2), data[1, ::2, ::2])
    b = read_frame(data, 3, dtype=None)  # the recording's own type
    assert b.dtype == np.uint16 and np.array_equal(b, data[3])
