"""Reading recordings: formats, metadata (fps, µm/px), lazy access and every error case."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import tifffile

from napari_eht_vp.core.errors import InputError, MetadataError, VideoReadError
from napari_eht_vp.core.video import (
    ColorConversionWarning,
    LazyFrames,
    Video,
    natural_sort_key,
    read_video,
    try_read_video,
    unit_to_um,
    write_tiff,
)


def _frames(T=5, Y=32, X=40, dtype=np.uint16, seed=0):
    rng = np.random.default_rng(seed)
    hi = 255 if dtype == np.uint8 else 60000
    if np.issubdtype(dtype, np.floating):
        return rng.random((T, Y, X)).astype(dtype)
    return rng.integers(0, hi, size=(T, Y, X)).astype(dtype)


# -- real recording ------------------------------------------------------------------------
@pytest.mark.realdata
def test_real_microbundle_metadata(shared_data):
    path = shared_data / "microbundle_real_100f.tif"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    v = read_video(path)
    assert v.shape == (100, 512, 512)
    assert v.dtype == np.uint16
    assert v.fps == pytest.approx(30.0, rel=1e-9)
    assert v.pixel_size_um == pytest.approx(4.0, rel=1e-9)
    assert v.metadata["missing"] == []
    assert isinstance(v.data, np.memmap)  # uncompressed: memory-mapped, not loaded
    ref = tifffile.imread(path, key=37)
    np.testing.assert_array_equal(v.data[37], ref)
    f = v.frame(37)
    assert f.dtype == np.float32 and f.shape == (512, 512)
    np.testing.assert_array_equal(f, ref.astype(np.float32))


# -- round trip and metadata ---------------------------------------------------------------
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_write_read_roundtrip_keeps_dtype_and_metadata(tmp_path, dtype):
    frames = _frames(dtype=dtype)
    p = write_tiff(tmp_path / "a.tif", frames, fps=37.5, pixel_size_um=1.625)
    v = read_video(p)
    assert v.dtype == dtype
    np.testing.assert_array_equal(np.asarray(v.data), frames)
    assert v.fps == pytest.approx(37.5, rel=1e-9)
    assert v.pixel_size_um == pytest.approx(1.625, rel=1e-6)
    assert v.metadata["missing"] == []
    # no temporary files left behind (atomic write)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.tif"]


def test_missing_metadata_is_reported_not_guessed(tmp_path):
    p = tmp_path / "plain.tif"
    tifffile.imwrite(p, _frames())  # no ImageJ, no resolution
    v = read_video(p)
    assert v.fps is None and v.pixel_size_um is None
    assert set(v.metadata["missing"]) == {"fps", "pixel_size_um"}
    with pytest.raises(MetadataError, match="frame rate") as e:
        v.require_fps()
    assert e.value.param == "fps"
    with pytest.raises(MetadataError, match="pixel size") as e:
        v.require_pixel_size()
    assert e.value.param == "pixel_size_um"
    w = v.with_metadata(fps=20.0, pixel_size_um=2.0)
    assert w.require_fps() == 20.0 and w.require_pixel_size() == 2.0
    assert w.metadata["missing"] == []
    assert v.fps is None  # original untouched


def test_write_without_metadata_then_missing(tmp_path):
    p = write_tiff(tmp_path / "b.tif", _frames(), fps=None, pixel_size_um=None)
    v = read_video(p)
    assert v.fps is None and v.pixel_size_um is None


@pytest.mark.parametrize("unit,factor", [("micron", 1.0), ("um", 1.0), ("\\u00B5m", 1.0),
                                         ("mm", 1000.0), ("nm", 1e-3)])
def test_imagej_units(tmp_path, unit, factor):
    p = tmp_path / "u.tif"
    # 0.5 units per pixel => resolution 2 px / unit
    tifffile.imwrite(p, _frames(), imagej=True, resolution=(2.0, 2.0),
                     metadata={"axes": "TYX", "unit": unit, "finterval": 0.04})
    v = read_video(p)
    assert v.pixel_size_um == pytest.approx(0.5 * factor, rel=1e-6)
    assert v.fps == pytest.approx(25.0)


def test_unit_parsing():
    for u in ("µm", "\u00b5m", "\u03bcm", "\\u00B5m", "um", "micron", "UM"):
        assert unit_to_um(u) == 1.0, u
    assert unit_to_um("mm") == 1000.0 and unit_to_um("nm") == 1e-3
    assert unit_to_um("Micron") == 1.0
    assert unit_to_um("pixel") is None
    assert unit_to_um(None) is None


def test_imagej_fps_key_without_finterval(tmp_path):
    p = tmp_path / "f.tif"
    tifffile.imwrite(p, _frames(), imagej=True, metadata={"axes": "TYX", "fps": 12.0})
    assert read_video(p).fps == pytest.approx(12.0)


def test_ome_tiff_metadata(tmp_path):
    p = tmp_path / "x.ome.tif"
    frames = _frames(T=6)
    tifffile.imwrite(p, frames, metadata={"axes": "TYX", "PhysicalSizeX": 650.0, "PhysicalSizeXUnit": "nm",
                                          "PhysicalSizeY": 650.0, "PhysicalSizeYUnit": "nm",
                                          "TimeIncrement": 20.0, "TimeIncrementUnit": "ms"})
    v = read_video(p)
    assert v.metadata["format"] == "ome-tiff"
    assert v.pixel_size_um == pytest.approx(0.65, rel=1e-9)
    assert v.fps == pytest.approx(50.0, rel=1e-9)
    np.testing.assert_array_equal(np.asarray(v.data), frames)


def test_compressed_tiff_is_lazy_and_exact(tmp_path):
    p = tmp_path / "c.tif"
    frames = _frames(T=7)
    tifffile.imwrite(p, frames, compression="zlib", imagej=True, metadata={"axes": "TYX", "finterval": 0.1})
    v = read_video(p)
    assert isinstance(v.data, LazyFrames)
    assert v.fps == pytest.approx(10.0)
    np.testing.assert_array_equal(v.data[3], frames[3])
    np.testing.assert_array_equal(v.data[2:5, 4:9, :3], frames[2:5, 4:9, :3])
    np.testing.assert_array_equal(np.asarray(v.data), frames)


def test_hyperstack_channel_and_z_selection(tmp_path):
    rng = np.random.default_rng(1)
    data = rng.integers(0, 4000, size=(4, 3, 2, 16, 20)).astype(np.uint16)  # T Z C Y X
    p = tmp_path / "h.tif"
    tifffile.imwrite(p, data, imagej=True, metadata={"axes": "TZCYX", "finterval": 0.5})
    with pytest.raises(VideoReadError) as err:
        read_video(p)
    msg = str(err.value)
    assert "TZCYX" in msg and "channel=" in msg and "z=" in msg and str(p) in msg
    v = read_video(p, channel=1, z=2)
    assert v.shape == (4, 16, 20)
    np.testing.assert_array_equal(np.asarray(v.data), data[:, 2, 1])
    assert v.fps == pytest.approx(2.0)
    with pytest.raises(VideoReadError, match="out of range"):
        read_video(p, channel=5, z=0)
    # what a front end must offer to choose (the GUI's channel / z-plane fields)
    from napari_eht_vp.core.video import stack_planes

    assert stack_planes(p) == {"channel": 2, "z": 3}
    for axes, arr, planes in (("TCYX", data[:, 0], {"channel": 2}), ("TZYX", data[:, :, 0], {"z": 3}),
                              ("TYX", data[:, 0, 0], {}), ("CYX", data[0, 0], {})):  # CYX: C is read as time
        tifffile.imwrite(tmp_path / f"{axes}.tif", arr, imagej=True, metadata={"axes": axes})
        assert stack_planes(tmp_path / f"{axes}.tif") == planes, axes
    assert stack_planes(tmp_path) == {}


def test_4d_stack_names_axes(tmp_path):
    data = _frames(T=3 * 4).reshape(3, 4, 32, 40)
    p = tmp_path / "tz.tif"
    tifffile.imwrite(p, data, imagej=True, metadata={"axes": "TZYX"})
    with pytest.raises(VideoReadError, match="TZYX") as err:
        read_video(p)
    assert "z=" in str(err.value)
    v = read_video(p, z=1)
    np.testing.assert_array_equal(np.asarray(v.data), data[:, 1])


def test_plain_z_stack_is_read_as_time(tmp_path):
    data = _frames(T=5)
    p = tmp_path / "z.tif"
    tifffile.imwrite(p, data, imagej=True, metadata={"axes": "ZYX"})
    v = read_video(p)
    assert v.n_frames == 5
    assert v.metadata["time_axis_from"] == "Z"


def test_single_frame_is_rejected(tmp_path):
    p = tmp_path / "one.tif"
    tifffile.imwrite(p, _frames(T=1)[0])
    with pytest.raises(VideoReadError, match="at least 2 frames") as err:
        read_video(p)
    assert str(p) in str(err.value)
    assert try_read_video(p) is None


def test_truncated_tiff(tmp_path):
    p = tmp_path / "t.tif"
    write_tiff(p, _frames(T=10, Y=64, X=64), fps=10, pixel_size_um=1)
    raw = p.read_bytes()
    for cut in (len(raw) // 2, len(raw) - 100, 200):
        q = tmp_path / f"cut{cut}.tif"
        q.write_bytes(raw[:cut])
        with pytest.raises(VideoReadError, match="truncated|corrupt|not a readable") as err:
            read_video(q)
        assert str(q) in str(err.value)
        assert try_read_video(q) is None


def test_garbage_and_unknown_formats(tmp_path):
    bad = tmp_path / "bad.tif"
    bad.write_bytes(b"this is not a tiff at all" * 10)
    with pytest.raises(VideoReadError, match="not a readable TIFF"):
        read_video(bad)
    unk = tmp_path / "notes.txt"
    unk.write_text("hello")
    with pytest.raises(VideoReadError, match="unknown recording format"):
        read_video(unk)
    assert try_read_video(unk) is None
    with pytest.raises(VideoReadError, match="no such file"):
        read_video(tmp_path / "nope.tif")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(VideoReadError, match="no TIFF frames"):
        read_video(empty)


def test_rgb_tiff_converted_with_warning(tmp_path):
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 255, size=(4, 20, 24, 3)).astype(np.uint8)
    p = tmp_path / "rgb.tif"
    tifffile.imwrite(p, rgb, photometric="rgb")
    with pytest.warns(ColorConversionWarning):
        v = read_video(p)
    assert v.shape == (4, 20, 24) and v.dtype == np.uint8
    expect = np.rint(rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114)
    np.testing.assert_allclose(np.asarray(v.data).astype(float), expect, atol=1.0)


# -- folders -------------------------------------------------------------------------------
def test_natural_sort_key():
    names = ["frame_10.tif", "frame_9.tif", "frame_100.tif", "frame_1.tif"]
    assert sorted(names, key=natural_sort_key) == ["frame_1.tif", "frame_9.tif", "frame_10.tif", "frame_100.tif"]


@pytest.mark.parametrize("pattern", ["{:04d}.TIF", "ex1_{:04d}.TIF", "frame_{}.tif"])
def test_folder_of_frames_natural_order(tmp_path, pattern):
    frames = _frames(T=12)
    for i, f in enumerate(frames):
        tifffile.imwrite(tmp_path / pattern.format(i), f)
    (tmp_path / "notes.txt").write_text("ignored")
    v = read_video(tmp_path)
    assert v.metadata["format"] == "tiff-folder"
    assert v.shape == (12, 32, 40)
    assert isinstance(v.data, LazyFrames)
    np.testing.assert_array_equal(np.asarray(v.data), frames)  # order 0..11 (frame_10 after frame_9)
    assert v.fps is None and "fps" in v.metadata["missing"]


def test_folder_with_mismatched_frame(tmp_path):
    for i in range(3):
        tifffile.imwrite(tmp_path / f"f{i}.tif", _frames(T=1)[0])
    tifffile.imwrite(tmp_path / "f3.tif", np.zeros((10, 10), np.uint16))
    with pytest.raises(VideoReadError, match="shape"):  # found from the headers, before any frame is read
        np.asarray(read_video(tmp_path).data)


# -- AVI -----------------------------------------------------------------------------------
def _write_avi(path, frames, fps, color=False):
    import cv2

    h, w = frames.shape[1:]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), isColor=True)
    assert vw.isOpened()
    for f in frames:
        bgr = np.stack([f, f, f], -1) if not color else np.stack([f, np.roll(f, 3, 0), 255 - f], -1)
        vw.write(bgr.astype(np.uint8))
    vw.release()


def test_avi_mjpg(tmp_path):
    from scipy import ndimage

    rng = np.random.default_rng(3)
    base = ndimage.gaussian_filter(rng.random((64, 80)), 3)
    base = (base - base.min()) / np.ptp(base) * 200 + 20
    frames = np.stack([np.roll(base, i, axis=1) for i in range(8)]).astype(np.uint8)
    p = tmp_path / "m.avi"
    _write_avi(p, frames, fps=24.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ColorConversionWarning)  # gray content: no warning
        v = read_video(p)
    assert v.shape == (8, 64, 80) and v.dtype == np.uint8
    assert v.fps == pytest.approx(24.0)
    assert v.pixel_size_um is None and "pixel_size_um" in v.metadata["missing"]
    err = np.abs(np.asarray(v.data).astype(float) - frames.astype(float))
    assert err.mean() < 3.0  # MJPG is lossy
    assert try_read_video(p) is not None


def test_avi_colour_warns(tmp_path):
    frames = _frames(T=4, Y=32, X=32, dtype=np.uint8)
    p = tmp_path / "c.avi"
    _write_avi(p, frames, fps=10.0, color=True)
    with pytest.warns(ColorConversionWarning):
        v = read_video(p)
    assert v.shape == (4, 32, 32)


def test_truncated_avi(tmp_path):
    frames = _frames(T=6, Y=32, X=32, dtype=np.uint8)
    p = tmp_path / "c.avi"
    _write_avi(p, frames, fps=10.0)
    q = tmp_path / "cut.avi"
    q.write_bytes(p.read_bytes()[:300])
    with pytest.raises(VideoReadError):
        read_video(q)
    assert try_read_video(q) is None


# -- Video object --------------------------------------------------------------------------
def test_video_from_array():
    frames = _frames(T=3)
    v = Video.from_array(frames, fps=10.0)
    assert v.n_frames == 3 and v.shape == (3, 32, 40)
    assert v.metadata["missing"] == ["pixel_size_um"]
    assert v.frame(-1).dtype == np.float32
    with pytest.raises(IndexError):
        v.frame(3)
    with pytest.raises(InputError) as e:  # given but invalid: InputError (unknown would be MetadataError)
        Video.from_array(frames, fps=-1.0)
    assert e.value.param == "fps"
    with pytest.raises(VideoReadError):
        Video.from_array(np.zeros((2, 3, 4, 5)))


def test_compressed_hyperstack_lazy_selection(tmp_path):
    rng = np.random.default_rng(5)
    data = rng.integers(0, 4000, size=(5, 2, 3, 16, 20)).astype(np.uint16)  # T Z C Y X
    p = tmp_path / "hc.tif"
    tifffile.imwrite(p, data, imagej=True, compression="zlib", metadata={"axes": "TZCYX", "finterval": 0.25})
    v = read_video(p, channel=2, z=1)
    assert isinstance(v.data, LazyFrames) and v.fps == pytest.approx(4.0)
    np.testing.assert_array_equal(v.data[4], data[4, 1, 2])
    np.testing.assert_array_equal(np.asarray(v.data), data[:, 1, 2])
    np.testing.assert_array_equal(v.data[-1], data[-1, 1, 2])


def test_lazy_avi_random_access(tmp_path, monkeypatch):
    from napari_eht_vp.core import video as vmod

    rng = np.random.default_rng(6)
    frames = np.stack([np.full((32, 48), 10 + 20 * i, np.uint8) + rng.integers(0, 5, (32, 48)).astype(np.uint8)
                       for i in range(10)])
    p = tmp_path / "l.avi"
    _write_avi(p, frames, fps=15.0)
    full = np.asarray(read_video(p).data)
    monkeypatch.setattr(vmod.opencv, "VIDEO_IN_MEMORY_BYTES", 0)
    v = read_video(p)
    assert v.metadata["storage"] == "lazy-seek" and v.n_frames == 10
    for i in (7, 2, 3, 9, 0):  # out of order: seeks
        np.testing.assert_array_equal(v.data[i], full[i])


def test_write_tiff_streams_lazy_frames_and_converts_dtypes(tmp_path):
    frames = _frames(T=6)
    src = write_tiff(tmp_path / "src.tif", frames, fps=5.0, pixel_size_um=2.0)
    tifffile.imwrite(tmp_path / "z.tif", frames, compression="zlib")
    lazy = read_video(tmp_path / "z.tif")
    assert isinstance(lazy.data, LazyFrames)
    out = write_tiff(tmp_path / "copy.tif", lazy.with_metadata(fps=5.0, pixel_size_um=2.0))
    v = read_video(out)
    np.testing.assert_array_equal(np.asarray(v.data), frames)
    assert v.fps == pytest.approx(5.0) and v.pixel_size_um == pytest.approx(2.0)
    assert src.is_file()
    # int32 within range -> uint16; float64 -> float32; negative ints rejected
    v32 = read_video(write_tiff(tmp_path / "i32.tif", frames.astype(np.int32)))
    assert v32.dtype == np.uint16
    vf = read_video(write_tiff(tmp_path / "f64.tif", frames.astype(np.float64) / 7))
    assert vf.dtype == np.float32
    from napari_eht_vp.core.errors import InputError

    with pytest.raises(InputError, match="outside"):
        write_tiff(tmp_path / "neg.tif", -frames.astype(np.int32) - 1)
    assert not (tmp_path / "neg.tif").exists()


def test_imagej_finterval_time_unit(tmp_path):
    p = tmp_path / "ms.tif"
    tifffile.imwrite(p, _frames(), imagej=True, metadata={"axes": "TYX", "finterval": 20.0, "tunit": "ms"})
    assert read_video(p).fps == pytest.approx(50.0)


def test_ome_plane_deltat_fallback(tmp_path):
    p = tmp_path / "d.ome.tif"
    tifffile.imwrite(p, _frames(T=4), metadata={"axes": "TYX", "Plane": {"DeltaT": [0, 40, 80, 120],
                                                                         "DeltaTUnit": ["ms"] * 4}})
    v = read_video(p)
    assert v.fps == pytest.approx(25.0)
    assert v.metadata["metadata_source"]["fps"] == "OME Plane DeltaT"
    assert v.pixel_size_um is None and v.metadata["missing"] == ["pixel_size_um"]
