"""Nikon ND2 recordings (core/video/nikon.py) read through the real ``nd2`` library from small
ND2 files written by ``nd2_files.write_nd2`` (see its docstring for what that shows and not)."""

from __future__ import annotations

import json
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("nd2")

from nd2_files import write_nd2  # noqa: E402

from napari_eht_vp.core.errors import DataWarning, MetadataError, MissingExtraError, VideoReadError  # noqa: E402
from napari_eht_vp.core.video import (ColorConversionWarning, LazyFrames, missing_extra, read_video,  # noqa: E402
                                      try_read_video)
from napari_eht_vp.core.video.container import to_gray  # noqa: E402


def _stack(shape, seed=0, dtype=np.uint16):
    return np.random.default_rng(seed).integers(0, 4000, shape).astype(dtype)


@pytest.fixture(scope="module")
def tpzc(tmp_path_factory):
    """6 time points x 2 positions x 3 planes x 2 channels, 0.65 µm/px, frames 12.5 ms apart."""
    frames = _stack((6, 2, 3, 2, 20, 24))
    path = tmp_path_factory.mktemp("nd2") / "multi.nd2"
    write_nd2(path, frames, "TPZCYX", pixel_size_um=0.65, period_ms=12.5)
    return path, frames


def test_one_channel_plane_and_position_with_fps_and_pixel_size(tpzc):
    path, frames = tpzc
    v = read_video(path, channel=1, z=2, position=1)
    assert v.shape == (6, 20, 24) and v.dtype == np.uint16
    assert np.array_equal(np.asarray(v.data), frames[:, 1, 2, 1])
    # one time point = 2 x 3 frames of the sequence, 12.5 ms apart -> 75 ms per time point
    assert v.fps == pytest.approx(1 / 0.075) and v.metadata["metadata_source"]["fps"] == "ND2 frame time stamps"
    assert v.pixel_size_um == pytest.approx(0.65) and v.metadata["missing"] == []
    assert v.metadata["selected"] == {"C": 1, "Z": 2, "P": 1}


def test_frames_are_decoded_one_at_a_time(tpzc, monkeypatch):
    import nd2

    path, frames = tpzc
    calls = []
    original = nd2.ND2File.read_frame
    monkeypatch.setattr(nd2.ND2File, "read_frame", lambda self, i: calls.append(int(i)) or original(self, i))
    v = read_video(path, channel=0, z=1, position=0)
    assert calls == [] and isinstance(v.data, LazyFrames)
    assert np.array_equal(v.data[4], frames[4, 0, 1, 0])
    # sequence index of (T=4, P=0, Z=1): 4 * (2 * 3) + 0 * 3 + 1
    assert calls == [25]


@pytest.mark.parametrize("kw, match, param", [
    ({"z": 0, "position": 0}, r"2 channels .* Pick one with channel= \(0…1\)", "channel"),
    ({"channel": 0, "position": 0}, r"3 z-planes .* z= \(0…2\)", "z"),
    ({"channel": 0, "z": 0}, r"2 positions .* position= \(0…1\)", "position"),
    ({"channel": 2, "z": 0, "position": 0}, r"channel=2 is out of range.*\(0…1\)", "channel"),
    ({"channel": 0, "z": 0, "position": 0, "time_axis": "Z"}, r"time_axis= applies to TIFF", "time_axis"),
])
def test_selection_errors_name_the_argument(tpzc, kw, match, param):
    with pytest.raises(VideoReadError, match=match) as e:
        read_video(tpzc[0], **kw)
    assert e.value.param == param


def test_fps_prefers_time_stamps_then_the_loop_period_and_warns_on_gaps(tmp_path):
    frames = _stack((8, 16, 16))
    # requested period 10 ms, acquired every 12.5 ms: the time stamps win
    write_nd2(tmp_path / "a.nd2", frames, "TYX", period_ms=10.0, times_ms=np.arange(8) * 12.5)
    assert read_video(tmp_path / "a.nd2").fps == pytest.approx(80.0)
    # no usable time stamps (all zero): the loop's period
    write_nd2(tmp_path / "b.nd2", frames, "TYX", period_ms=20.0, times_ms=np.zeros(8))
    v = read_video(tmp_path / "b.nd2")
    assert v.fps == pytest.approx(50.0) and "period" in v.metadata["metadata_source"]["fps"]
    # neither ("no delay" loop without stamps): unknown, and the error names the parameter
    write_nd2(tmp_path / "c.nd2", frames, "TYX", period_ms=0.0, times_ms=np.zeros(8))
    v = read_video(tmp_path / "c.nd2")
    assert v.fps is None and "fps" in v.metadata["missing"]
    with pytest.raises(MetadataError) as e:
        v.require_fps()
    assert e.value.param == "fps"
    # a dropped frame (one interval doubled): warned, median interval kept
    t = np.arange(8) * 12.5
    t[5:] += 12.5
    write_nd2(tmp_path / "d.nd2", frames, "TYX", period_ms=12.5, times_ms=t)
    with pytest.warns(DataWarning, match="frame intervals are uneven"):
        v = read_video(tmp_path / "d.nd2")
    assert v.fps == pytest.approx(80.0)


def test_uncalibrated_file_has_no_pixel_size(tmp_path):
    write_nd2(tmp_path / "u.nd2", _stack((4, 16, 16)), "TYX", pixel_size_um=None, period_ms=20.0)
    v = read_video(tmp_path / "u.nd2")
    assert v.pixel_size_um is None and v.metadata["missing"] == ["pixel_size_um"]  # nd2 itself reports 1.0


def test_rgb_frames_become_gray(tmp_path):
    rgb = _stack((5, 12, 14, 3), dtype=np.uint8)
    write_nd2(tmp_path / "rgb.nd2", rgb, "TYXS", period_ms=20.0)
    with pytest.warns(ColorConversionWarning):
        v = read_video(tmp_path / "rgb.nd2")
    assert v.dtype == np.uint8 and np.array_equal(v.data[3], to_gray(rgb[3]))


def test_z_stack_without_time_loop_is_refused(tmp_path):
    write_nd2(tmp_path / "z.nd2", _stack((5, 16, 16)), "ZYX")
    with pytest.raises(VideoReadError, match="no time loop"):
        read_video(tmp_path / "z.nd2")


def test_broken_and_foreign_files(tmp_path, tpzc):
    data = tpzc[0].read_bytes()
    (tmp_path / "cut.nd2").write_bytes(data[: len(data) // 2])
    with pytest.raises(VideoReadError, match="not a readable ND2 file"):
        read_video(tmp_path / "cut.nd2", channel=0, z=0, position=0)
    (tmp_path / "text.nd2").write_text("not an nd2 file")
    with pytest.raises(VideoReadError, match="not a readable ND2 file"):
        read_video(tmp_path / "text.nd2")
    assert try_read_video(tmp_path / "text.nd2") is None
    assert try_read_video(tmp_path / "cut.nd2") is None


def test_missing_library_names_the_extra(tmp_path, monkeypatch):
    write_nd2(tmp_path / "a.nd2", _stack((4, 16, 16)), "TYX", period_ms=20.0)
    monkeypatch.setitem(sys.modules, "nd2", None)  # import nd2 -> ImportError
    with pytest.raises(MissingExtraError, match=r'pip install "napari-eht-vp\[nd2\]"') as e:
        read_video(tmp_path / "a.nd2")
    assert e.value.extra == "nd2" and isinstance(e.value, VideoReadError)
    assert try_read_video(tmp_path / "a.nd2") is None
    assert isinstance(missing_extra(tmp_path / "a.nd2"), MissingExtraError)


def test_napari_reader(tmp_path, monkeypatch):
    from napari_eht_vp._napari.reader import get_reader

    frames = _stack((4, 16, 18))
    write_nd2(tmp_path / "a.nd2", frames, "TYX", pixel_size_um=0.5, period_ms=20.0)
    (data, kwargs, kind), = get_reader(str(tmp_path / "a.nd2"))(str(tmp_path / "a.nd2"))
    assert kind == "image" and np.array_equal(np.asarray(data), frames)
    assert tuple(kwargs["scale"])[-2:] == (0.5, 0.5)
    (tmp_path / "x.nd2").write_text("no")
    assert get_reader(str(tmp_path / "x.nd2")) is None
    monkeypatch.setitem(sys.modules, "nd2", None)
    reader = get_reader(str(tmp_path / "a.nd2"))  # a reader that explains what to install
    with pytest.raises(MissingExtraError, match=r"napari-eht-vp\[nd2\]"):
        reader(str(tmp_path / "a.nd2"))


@pytest.mark.slow
def test_track_cli_on_a_two_position_nd2(tmp_path):
    """`eht-vp track` on position 1 of an ND2 (position 0: noise) takes fps and µm/px from the
    file and measures the synthetic recording's force."""
    import pandas as pd

    from napari_eht_vp.cli import main
    from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
    from napari_eht_vp.core.twitch import HillTwitch

    K = 2.0  # µN/µm
    sp = SyntheticParams(shape_yx=(100, 260), n_frames=30, fps=50.0, noise_sigma=0.003, seed=1)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=2.5, onset_s=0.04)
    rec = generate(sp, AnalyticContraction(sp, peak_displacement_px=3.0, twitch=tw))
    folder = rec.save(tmp_path / "rec")
    frames = np.asarray(rec.frames)
    noise = np.random.default_rng(3).integers(0, 60000, frames.shape).astype(frames.dtype)
    both = np.stack([noise, frames], axis=1)  # T P Y X
    write_nd2(tmp_path / "rec.nd2", both, "TPYX", pixel_size_um=rec.pixel_size_um,
              times_ms=np.arange(2 * rec.n_frames) * 500.0 / rec.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["track", str(tmp_path / "rec.nd2"), "--position", "1", "--roi", str(folder / "roi.json"),
                   "--pillars", str(folder / "pillars.json"), "--pillar-stiffness", str(K), "--rows", "3",
                   "--cols", "8", "--method", "dis", "--out", str(tmp_path / "run"), "--quiet"])
    assert rc == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    session = json.loads((tmp_path / "run" / "session.json").read_text())
    assert session["position"] == 1
    assert summary["fps"] == pytest.approx(rec.fps) and summary["pixel_size_um"] == pytest.approx(rec.pixel_size_um)
    assert summary["video"]["path"].endswith("rec.nd2")
    force = pd.read_csv(tmp_path / "run" / "force.csv")["force_uN"].to_numpy()
    truth = rec.truth.force_uN(K).force_uN
    assert abs(force.max() / truth.max() - 1) < 0.03


def test_napari_opens_a_multi_position_file_and_setup_picks_the_plane(tpzc, make_napari_viewer, qtbot):
    """The T×P×Z×C file opens in napari at position 0, z-plane 0, channel 0 (it was refused: the
    reader returned None); 1. Setup's channel / z-plane / position fields pick another plane, and
    the session carries it (eht-vp track --channel/--z/--position)."""
    from napari_eht_vp._napari.reader import get_reader
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.video import stack_planes

    path, frames = tpzc
    assert stack_planes(path) == {"channel": 2, "z": 3, "position": 2}
    viewer = make_napari_viewer()
    w = SetupWidget(viewer)
    qtbot.addWidget(w)
    (data, kwargs, kind), = get_reader(str(path))(str(path))
    layer = viewer.add_image(data, **kwargs)
    assert np.array_equal(np.asarray(layer.data[:]), frames[:, 0, 0, 0])
    assert not w.planes_box.isHidden() and w.plane_spins["position"].maximum() == 1
    w.apply_planes(channel=1, z=2, position=1)
    assert np.array_equal(np.asarray(layer.data[:]), frames[:, 1, 2, 1])
    assert [w.plane_spins[k].value() for k in ("channel", "z", "position")] == [1, 2, 1]
    s = w.session()
    assert (s.channel, s.z, s.position) == (1, 2, 1)
