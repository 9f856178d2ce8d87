"""Reliability matrix, part 3: no silent corruption in the readers (docs/reliability.md §3)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import tifffile

from napari_eht_vp.cli import main
from napari_eht_vp.core.errors import VideoReadError
from napari_eht_vp.core.video import ShortReadWarning, TimeAxisWarning, read_video


def _frames(T=30, Y=32, X=40, seed=0):
    return np.random.default_rng(seed).integers(100, 4000, (T, Y, X)).astype(np.uint16)


def test_folder_with_one_float_frame_among_uint16(tmp_path):
    fr = _frames(T=5)
    for i, f in enumerate(fr):
        tifffile.imwrite(tmp_path / f"f{i:02d}.tif", f)
    tifffile.imwrite(tmp_path / "f03.tif", fr[3].astype(np.float32) * 1.5)
    with pytest.raises(VideoReadError, match="f00.tif is uint16 but f03.tif is float32"):
        read_video(tmp_path)


def test_lazy_frames_never_wrap_around(tmp_path):
    from napari_eht_vp.core.video import LazyFrames

    lf = LazyFrames(2, (4, 4), np.uint16, lambda i: np.full((4, 4), 70000.0 * i, np.float32))
    with pytest.raises(VideoReadError, match="wrap"):
        lf[1]


def test_truncated_avi_warns_with_the_count(tmp_path):
    import cv2

    fr = (np.random.default_rng(1).random((40, 64, 80)) * 255).astype(np.uint8)
    w = cv2.VideoWriter(str(tmp_path / "a.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 20.0, (80, 64), False)
    for f in fr:
        w.write(f)
    w.release()
    data = (tmp_path / "a.avi").read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[: len(data) // 2])
    with pytest.warns(ShortReadWarning, match=r"only (\d+) of the 40 frames"):
        v = read_video(tmp_path / "cut.avi")
    assert 2 <= v.n_frames < 40 and v.metadata["frames_announced"] == 40


@pytest.mark.parametrize("kw", [dict(compression="zlib"), dict(), dict(imagej=True, compression="zlib",
                                                                          metadata={"axes": "TYX"}),
                                dict(imagej=True, metadata={"axes": "TYX"})],
                         ids=["zlib", "plain", "imagej-zlib", "imagej"])
def test_partial_tiff_reports_readable_frames(tmp_path, kw):
    tifffile.imwrite(tmp_path / "c.tif", _frames(), **kw)
    data = (tmp_path / "c.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(data[: 2 * len(data) // 3])
    with pytest.raises(VideoReadError, match=r"truncated: only \d+ frame\(s\) of the 30 it announces") as e:
        read_video(tmp_path / "cut.tif")
    n = int(str(e.value).split("only ")[1].split(" ")[0])
    assert 15 <= n <= 21  # two thirds of the file: about two thirds of the frames


def test_imagej_stack_without_axes_with_interval_is_time(tmp_path):
    fr = _frames(T=12)
    tifffile.imwrite(tmp_path / "ij.tif", fr, imagej=True, metadata={"finterval": 0.05})  # tifffile: CYX
    with pytest.warns(TimeAxisWarning, match="reading them as a time series") as rec:
        v = read_video(tmp_path / "ij.tif")
    assert v.shape == (12, 32, 40) and v.fps == pytest.approx(20.0)
    assert [w.message.param for w in rec if w.category is TimeAxisWarning] == ["time_axis"]  # CLI: --time-axis
    np.testing.assert_array_equal(np.asarray(v.data[7]), fr[7])


def test_imagej_stack_without_axes_or_interval_needs_time_axis(tmp_path):
    fr = _frames(T=12)
    tifffile.imwrite(tmp_path / "ij.tif", fr, imagej=True)
    with pytest.raises(VideoReadError, match="time_axis='C'"):
        read_video(tmp_path / "ij.tif")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        v = read_video(tmp_path / "ij.tif", time_axis="c")
    assert v.shape == (12, 32, 40)
    np.testing.assert_array_equal(np.asarray(v.data[11]), fr[11])
    with pytest.raises(VideoReadError, match="not an axis of this file"):
        read_video(tmp_path / "ij.tif", time_axis="Q")


class _Captured(BaseException):  # not caught by main()'s handlers
    pass


@pytest.mark.parametrize("flags, field, value", [(["--time-axis", "C"], "time_axis", "C"),
                                                  (["--channel", "1"], "channel", 1), (["--z", "2"], "z", 2)])
def test_cli_passes_channel_z_time_axis(tmp_path, monkeypatch, capsys, flags, field, value):
    from napari_eht_vp.core import pipeline

    seen = {}

    def capture(video, session, **kw):
        seen["session"] = session
        raise _Captured

    monkeypatch.setattr(pipeline, "run_track", capture)
    tifffile.imwrite(tmp_path / "v.tif", _frames(T=4))
    with pytest.raises(_Captured):
        main(["track", str(tmp_path / "v.tif"), "--auto-roi", "--out", str(tmp_path / "run"), *flags])
    assert getattr(seen["session"], field) == value


def test_4d_advice_names_existing_flags(tmp_path, capsys):
    tifffile.imwrite(tmp_path / "h.tif", np.zeros((4, 3, 16, 20), np.uint16), imagej=True,
                     metadata={"axes": "TZYX"})
    with pytest.raises(VideoReadError, match=r"z= \(0…2\)") as e:
        read_video(tmp_path / "h.tif")
    assert e.value.param == ("z",)
    # the CLI turns it into a flag that exists on 'eht-vp track' (before: "--channel / --z", absent)
    code = main(["track", str(tmp_path / "h.tif"), "--auto-roi", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2 and "Use --z." in err
    from napari_eht_vp.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert all(f in sub.choices["track"].format_help() for f in ("--channel", "--z", "--time-axis"))
