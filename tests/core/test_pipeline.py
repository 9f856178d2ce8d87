"""run_track: the whole pipeline from arrays against synthetic ground truth, bad inputs,
cancelling, and (skipped without ../shared/data) a plausibility check on the real movie."""

import json
import warnings

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.particles import GridParams
from napari_eht_vp.core.pillars import PillarParams
from napari_eht_vp.core.pipeline import mean_displacement_um, run_track
from napari_eht_vp.core.rundir import read_run
from napari_eht_vp.core.session import Session
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch
from napari_eht_vp.core.video import Video

K = 2.677


@pytest.fixture(scope="module")
def rec():
    # 70 frames at 100 fps, two full 3 Hz twitches with 6 px peak pillar displacement
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=70, fps=100.0, noise_sigma=0.002, seed=7)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    return generate(sp, AnalyticContraction(sp, peak_displacement_px=6.0, twitch=tw)), tw


@pytest.fixture(scope="module")
def result(rec, tmp_path_factory):
    r, _ = rec
    out = tmp_path_factory.mktemp("run")
    calls = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_track(r.video, roi=r.params.roi_polygon(), pillars=PillarParams(**r.params.pillar_points(),
                        stiffness_uN_per_um=K), grid=GridParams(rows=5, cols=20, inset_px=6.0),
                        flow=FlowParams(method="tvl1"), out_dir=out, progress=lambda d, t: calls.append((d, t)),
                        truth=r.truth.describe())
    return res, out, calls


def test_vp_accuracy_through_pipeline(rec, result):
    r, _ = rec
    res, _, _ = result
    tr = res.tracks
    # automatic rest frame: a frame where the tissue is at rest (the twitch tail < 0.05 px)
    rest = tr.positions_px[tr.reference_frame]
    true = r.truth.positions_px(rest)
    assert np.abs(true[tr.reference_frame] - rest).max() < 0.05
    err = np.hypot(*np.moveaxis(tr.positions_px - true, -1, 0))
    assert np.abs(true - true[0]).max() > 5.0
    assert float(np.sqrt((err ** 2).mean())) <= 0.05
    assert tr.n_tracks == 100 and set(tr.row) == set(range(5))


def test_force_and_beats_through_pipeline(rec, result):
    r, tw = rec
    res, _, _ = result
    truth = r.truth.force_uN(K)
    f = res.force
    assert abs(f.force_uN.max() - truth.force_uN.max()) / truth.force_uN.max() < 0.03
    b = res.beats["force"]
    assert b.n_beats == 2 and b.n_complete == 2
    assert b.rate_hz == pytest.approx(3.0, rel=0.01)
    m = tw.metrics()
    frame = 1 / r.fps
    for key in ("time_to_peak_s", "rt50_s", "rt90_s"):
        assert abs(b.mean[key] - m[key]) < frame, key
    d = res.beats["displacement"]
    assert d.n_beats == 2 and d.rate_hz == pytest.approx(b.rate_hz, rel=0.02)


def test_run_folder_contents(rec, result):
    r, _ = rec
    res, out, calls = result
    for name in ("tracks.csv", "force.csv", "pillars.csv", "beats.csv", "summary.json", "session.json"):
        assert (out / name).is_file(), name
    run = read_run(out)
    np.testing.assert_allclose(run.tracks.positions_px, res.tracks.positions_px, atol=1e-5)
    np.testing.assert_allclose(run.force.force_uN, res.force.force_uN, atol=1e-5)
    s = json.loads((out / "summary.json").read_text())
    for key in ("fps", "pixel_size_um", "axis_yx", "reference_frame", "roi", "grid", "pillars", "flow",
                "pillar_stiffness_uN_per_um", "software", "metrics", "truth", "session"):
        assert key in s, key
    assert s["pillar_stiffness_uN_per_um"] == K and s["fps"] == 100.0 and s["pixel_size_um"] == 4.0
    assert s["flow"]["method"] == "tvl1" and len(s["flow"]["bbox"]) == 4
    np.testing.assert_allclose(s["pillars"]["left"], [r.params.pillar_left_yx])
    header = (out / "pillars.csv").read_text().splitlines()[0].split(",")
    assert {"left_x_px", "right_x_um", "deflection_left_px", "deflection_right_um"} <= set(header)
    beats = (out / "beats.csv").read_text().splitlines()
    assert len(beats) == 1 + 2 + 2  # force and displacement beats
    # the session written with the run reproduces the inputs
    sess = Session.load(out / "session.json")
    assert sess.fps == 100.0 and len(sess.particles) == 100
    # progress: flow frames then pillars, ending at total
    assert calls[-1][0] == calls[-1][1] == r.params.n_frames + 2


def test_mean_displacement_rises_on_contraction(result):
    res, _, _ = result
    d = mean_displacement_um(res.tracks)
    assert d[res.tracks.reference_frame] == 0 and d.max() > 4.0


def test_cancel_from_progress(rec, tmp_path):
    r, _ = rec

    class Stop(Exception):
        pass

    def progress(done, total):
        if done >= 3:
            raise Stop

    with pytest.raises(Stop):
        run_track(r.video, roi=r.params.roi_polygon(), flow=FlowParams(method="dis"), out_dir=tmp_path / "x",
                  progress=progress)
    assert not (tmp_path / "x" / "summary.json").exists()


def test_session_drives_the_run_and_edited_particles_are_kept(rec, tmp_path):
    r, _ = rec
    s = Session(fps=100.0, pixel_size_um=4.0, roi=r.params.roi_polygon().tolist(),
                flow=FlowParams(method="dis", reference_frame=0), fit={"E_kPa": 12.0})
    pts = np.array([[80.0, 150.0], [75.0, 260.0], [90.5, 200.25]])
    s.set_particles(pts, track_id=[3, 8, 42], row=[0, 0, -1], col=[1, 2, -1])
    res = run_track(Video.from_array(r.frames), s)  # no metadata in the video: the session's is used
    np.testing.assert_array_equal(res.tracks.track_id, [3, 8, 42])
    np.testing.assert_allclose(res.tracks.positions_px[0], pts)
    true = r.truth.positions_px(pts)
    assert float(np.sqrt(((res.tracks.positions_px - true) ** 2).sum(-1).mean())) < 0.05
    assert res.force is None and "displacement" in res.beats
    assert res.session.fit.E_kPa == 12.0  # the fit options go with the run's session (session.json)


def test_missing_metadata_and_bad_inputs(rec):
    r, _ = rec
    bare = Video.from_array(r.frames[:10])
    roi = r.params.roi_polygon()
    with pytest.raises(MetadataError, match="frame rate") as e:
        run_track(bare, roi=roi, pixel_size_um=4.0)
    assert e.value.param == "fps"
    with pytest.raises(MetadataError, match="pixel size") as e:
        run_track(bare, roi=roi, fps=100.0)
    assert e.value.param == "pixel_size_um"
    v = Video.from_array(r.frames[:10], fps=100.0, pixel_size_um=4.0)
    with pytest.raises(InputError, match="No ROI"):
        run_track(v)
    with pytest.raises(InputError, match="outside the image"):
        run_track(v, roi=[[500, 500], [600, 500], [600, 700]])
    with pytest.raises(InputError, match="rows"):
        run_track(v, roi=roi, grid=GridParams(rows=0, cols=4))
    with pytest.raises(InputError, match="too small"):
        run_track(v, roi=[[70, 200], [74, 200], [74, 260], [70, 260]])
    with pytest.raises(InputError, match="outside"):
        run_track(v, roi=roi, pillars={"left": [[80, -40]], "right": [[80, 360]]})


def test_auto_roi(rec):
    r, _ = rec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_track(Video.from_array(r.frames[:20], fps=100.0, pixel_size_um=4.0), auto_roi=True,
                        pillars=r.params.pillar_points(), flow=FlowParams(method="dis", reference_frame=0))
    assert res.summary["roi"] is not None and res.tracks.n_tracks == 100


def test_tilted_tissue_with_auto_roi():
    # pillars on a line 18° off the image axes: grid, axis, deflection sign and force follow it
    sp = SyntheticParams(shape_yx=(260, 420), n_frames=40, fps=100.0, noise_sigma=0.002, seed=4,
                         pillar_left_yx=(80, 60), pillar_right_yx=(180, 360))
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    r = generate(sp, AnalyticContraction(sp, peak_displacement_px=4.0, twitch=tw))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_track(r.video, auto_roi=True, pillars=PillarParams(**sp.pillar_points(), stiffness_uN_per_um=2.0),
                        flow=FlowParams(method="tvl1", reference_frame=0))
    tr = res.tracks
    # the axis joins the pillar-top centres fitted from the points (issue 12): within 1e-4 of the truth
    np.testing.assert_allclose(tr.axis_yx, sp.axis_yx, atol=1e-4)
    true = r.truth.positions_px(tr.positions_px[0])
    assert float(np.sqrt(((tr.positions_px - true) ** 2).sum(-1).mean())) < 0.05
    truth = r.truth.force_uN(2.0)
    assert abs(res.force.force_uN.max() / truth.force_uN.max() - 1) < 0.03
    # columns are perpendicular to the tilted axis
    s_ = tr.positions_px[0] @ tr.axis_yx
    for c in np.unique(tr.col):
        assert np.ptp(s_[tr.col == c]) < 1e-6


# -- real data ------------------------------------------------------------------------------------

@pytest.mark.realdata
@pytest.mark.slow
def test_real_movie_plausible(shared_data, tmp_path):
    import tifffile

    from napari_eht_vp.core.pillars import pillar_points_from_mask

    movie = shared_data / "microbundle_real_100f.tif"
    labels = tifffile.imread(shared_data / "microbundle_real_100f_pillars.tif")
    pts, radius = pillar_points_from_mask(labels)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_track(movie, auto_roi=True, pillars=PillarParams(**pts, radius_px=radius, stiffness_uN_per_um=K),
                        fps=30.0, pixel_size_um=4.0, out_dir=tmp_path / "real")
    f = res.beats["force"]
    d = res.beats["displacement"]
    assert 3 <= f.n_beats <= 5 and 3 <= d.n_beats <= 5
    assert f.rate_hz == pytest.approx(d.rate_hz, rel=0.05)
    peak_px = max(res.summary["pillar_tracking"]["peak_deflection_left_px"],
                  res.summary["pillar_tracking"]["peak_deflection_right_px"])
    assert 0.5 < peak_px < 3.0
    assert 0.5 < f.rate_hz < 2.0
    assert np.median(res.tracks.quality) > 0.5
