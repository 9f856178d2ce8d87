"""Zeiss CZI recordings (core/video/zeiss.py): small real CZI files written by ZEISS's own
``pylibCZIrw`` (libCZI), their XML metadata set as ZEN writes it (scaling in metres per pixel,
the T interval increment in seconds), read back through the package."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

czi = pytest.importorskip("pylibCZIrw.czi")

from napari_eht_vp.core.errors import MetadataError, MissingExtraError, VideoReadError  # noqa: E402
from napari_eht_vp.core.video import ColorConversionWarning, LazyFrames, read_video, try_read_video  # noqa: E402
from napari_eht_vp.core.video.container import to_gray  # noqa: E402


def write_czi(path, planes: dict, *, pixel_size_um=0.8, interval_s=0.025, locations=None):
    """``planes``: {(scene, t, z, c): (Y, X) gray or (Y, X, 3) BGR array}. Scaling and the T
    interval are then written into the document's XML the way ZEN stores them."""
    with czi.create_czi(str(path), exist_ok=True) as w:
        for (s, t, z, c), a in planes.items():
            w.write(a, plane={"T": t, "Z": z, "C": c}, scene=s, location=(locations or {}).get(s, (0, 0)))
        w.write_metadata(document_name="test")
    with czi.edit_czi(str(path)) as e:
        root = ET.fromstring(e.read_metadata_xml())
        meta = root.find("Metadata")
        items = meta.find("Scaling/Items")
        for d in list(items):
            items.remove(d)
        if pixel_size_um is not None:
            for axis in "XY":
                d = ET.SubElement(items, "Distance", Id=axis)
                ET.SubElement(d, "Value").text = repr(pixel_size_um * 1e-6)
                ET.SubElement(d, "DefaultUnitFormat").text = "µm"
        if interval_s is not None:
            dims = meta.find("Information/Image/Dimensions")
            iv = ET.SubElement(ET.SubElement(ET.SubElement(dims, "T"), "Positions"), "Interval")
            ET.SubElement(iv, "Start").text = "0"
            ET.SubElement(iv, "Increment").text = repr(interval_s)
        with e.edit_session() as b:
            b.set_xml(ET.tostring(root, encoding="unicode"))


def _frames(shape, seed=0, dtype=np.uint16):
    return np.random.default_rng(seed).integers(0, 4000, shape).astype(dtype)


@pytest.fixture(scope="module")
def tzc(tmp_path_factory):
    """7 time points x 2 planes x 2 channels (uint16), 0.8 µm/px, 25 ms per frame."""
    f = _frames((7, 2, 2, 18, 22))
    path = tmp_path_factory.mktemp("czi") / "tzc.czi"
    write_czi(path, {(0, t, z, c): f[t, z, c] for t in range(7) for z in range(2) for c in range(2)})
    return path, f


def test_one_channel_and_plane_with_fps_and_pixel_size(tzc):
    path, f = tzc
    v = read_video(path, channel=1, z=0)
    assert v.shape == (7, 18, 22) and v.dtype == np.uint16
    assert np.array_equal(np.asarray(v.data), f[:, 0, 1])
    assert v.fps == pytest.approx(40.0) and v.pixel_size_um == pytest.approx(0.8)
    assert v.metadata["metadata_source"] == {"pixel_size_um": "CZI Scaling Distance X (m)",
                                             "fps": "CZI T interval increment (s)"}


def test_frames_are_composed_one_at_a_time(tzc, monkeypatch):
    path, f = tzc
    calls = []
    original = czi.CziReader.read
    monkeypatch.setattr(czi.CziReader, "read", lambda self, **kw: calls.append(kw["plane"]) or original(self, **kw))
    v = read_video(path, channel=0, z=1)
    assert calls == [] and isinstance(v.data, LazyFrames)
    assert np.array_equal(v.data[5], f[5, 1, 0]) and calls == [{"T": 5, "Z": 1, "C": 0}]


@pytest.mark.parametrize("kw, match, param", [
    ({"z": 0}, r"2 channels .* channel= \(0…1\)", "channel"),
    ({"channel": 0}, r"2 z-planes .* z= \(0…1\)", "z"),
    ({"channel": 0, "z": 0, "position": 1}, r"position=1 was given but the recording has no scene axis", "position"),
])
def test_selection_errors(tzc, kw, match, param):
    with pytest.raises(VideoReadError, match=match) as e:
        read_video(tzc[0], **kw)
    assert e.value.param == param


def test_scenes_are_positions(tmp_path):
    f = _frames((2, 5, 16, 20), seed=2)  # scene, T, Y, X
    write_czi(tmp_path / "s.czi", {(s, t, 0, 0): f[s, t] for s in range(2) for t in range(5)},
              locations={0: (0, 0), 1: (100, 0)})
    with pytest.raises(VideoReadError, match=r"2 scenes .* position= \(0…1\)"):
        read_video(tmp_path / "s.czi")
    for s in range(2):
        assert np.array_equal(np.asarray(read_video(tmp_path / "s.czi", position=s).data), f[s])


def test_without_time_interval_or_scaling(tmp_path):
    write_czi(tmp_path / "n.czi", {(0, t, 0, 0): _frames((12, 12), t) for t in range(4)}, pixel_size_um=None,
              interval_s=None)
    v = read_video(tmp_path / "n.czi")
    assert v.fps is None and v.pixel_size_um is None and v.metadata["missing"] == ["fps", "pixel_size_um"]
    with pytest.raises(MetadataError):
        v.require_fps()


def test_bgr_frames_become_gray(tmp_path):
    bgr = _frames((4, 10, 12, 3), dtype=np.uint8)
    write_czi(tmp_path / "c.czi", {(0, t, 0, 0): bgr[t] for t in range(4)})
    with pytest.warns(ColorConversionWarning):
        v = read_video(tmp_path / "c.czi")
    assert v.dtype == np.uint8 and np.array_equal(v.data[2], to_gray(bgr[2][..., ::-1]))


def test_foreign_and_truncated_files(tmp_path, tzc):
    (tmp_path / "x.czi").write_text("not a czi")
    with pytest.raises(VideoReadError, match="not a CZI file"):
        read_video(tmp_path / "x.czi")
    assert try_read_video(tmp_path / "x.czi") is None
    data = tzc[0].read_bytes()
    (tmp_path / "cut.czi").write_bytes(data[: len(data) // 3])
    with pytest.raises(VideoReadError, match="not a readable CZI file"):
        np.asarray(read_video(tmp_path / "cut.czi", channel=0, z=0).data)


def test_missing_library_names_the_extra(tzc, monkeypatch):
    monkeypatch.setitem(sys.modules, "pylibCZIrw.czi", None)
    with pytest.raises(MissingExtraError, match=r'pip install "napari-eht-vp\[czi\]"'):
        read_video(tzc[0], channel=0, z=0)
    assert try_read_video(tzc[0]) is None


def test_plane_counts_for_the_front_ends(tzc, tmp_path):
    """What napari's 1. Setup offers to choose: channels and planes (scenes as position), none for
    a single time series."""
    from napari_eht_vp.core.video import stack_planes, try_read_video

    path, f = tzc
    assert stack_planes(path) == {"channel": 2, "z": 2}
    v = try_read_video(path, channel=1, z=1)
    np.testing.assert_array_equal(np.asarray(v.data), f[:, 1, 1])
    write_czi(tmp_path / "t.czi", {(0, t, 0, 0): f[t, 0, 0] for t in range(7)})
    assert stack_planes(tmp_path / "t.czi") == {}
