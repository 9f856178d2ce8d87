"""Beat detection and beat metrics (core/beats.py) against traces with analytically known values,
and (skipped without ../shared/data) consistency on the real movie's pillar force."""

import csv
import math
import warnings

import numpy as np
import pytest

from napari_eht_vp.core.beats import (BEAT_KEYS, BeatParams, BeatWarning, add_force_metrics, add_shortening,
                                      beat_columns, beats_to_csv, cross_section_um2, detect_beats)
from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.pillars import ForceTrace
from napari_eht_vp.core.twitch import HillTwitch

FPS = 100.0


def _truth(tw: HillTwitch, amp: float, onset_fraction: float = 0.002) -> dict:
    """Every timing metric of one twitch on a 1 µs grid, with the module's definitions."""
    s = np.arange(0.0, 1.5, 1e-6)
    f = amp * tw.shape(s)
    i = int(np.argmax(f))
    a = f[i]
    g = np.gradient(f, s)

    def up(level):
        return s[np.flatnonzero(f[:i] <= level)[-1]]

    def down(level):
        return s[i + np.flatnonzero(f[i:] <= level)[0]]

    return {
        "time_to_peak_s": s[i] - up(onset_fraction * a), "contraction_time_s": up(0.9 * a) - up(0.1 * a),
        "rt50_s": down(0.5 * a) - s[i], "rt90_s": down(0.1 * a) - s[i],
        "duration_50_s": down(0.5 * a) - up(0.5 * a), "duration_90_s": down(0.1 * a) - up(0.1 * a),
        "max_contraction_velocity": g.max(), "max_relaxation_velocity": -g.min(), "amplitude": a,
    }


# measured (this module's docstring numbers): worst |error| over three onsets, in frames / relative
#   100 fps: timings <= 0.022 frame, velocities <= 0.09 %, amplitude 0.02 %
#    30 fps: time to peak 0.17 frame (the s^3 onset at 0.2 % of A), other timings <= 0.04 frame,
#            velocities <= 1.2 %
@pytest.mark.parametrize("fps,tol_frames,tol_ttp,tol_vel", [(100.0, 0.05, 0.05, 0.005), (30.0, 0.08, 0.25, 0.02)])
@pytest.mark.parametrize("onset", [0.1, 0.1037, 0.1071])  # activation on and between frames
def test_metrics_match_the_analytic_twitch(fps, tol_frames, tol_ttp, tol_vel, onset):
    tw = HillTwitch(rate_hz=0.5, onset_s=onset, peak_kPa=2.0)  # relaxes fully between beats
    t = np.arange(0.0, 8.0, 1 / fps)
    res = detect_beats(tw.tension_kPa(t), fps)
    truth = _truth(tw, 2.0)
    assert res.n_beats == 4 and res.n_complete == 4
    for b in res.beats:
        assert b["onset_s"] + b["time_to_peak_s"] == pytest.approx(b["peak_s"])
        for key, v in truth.items():
            if key.endswith("_s"):
                tol = (tol_ttp if key == "time_to_peak_s" else tol_frames) / fps
                assert abs(b[key] - v) < tol, (key, b[key], v)
            elif key == "amplitude":
                assert b[key] == pytest.approx(v, rel=1e-3)
            else:
                assert b[key] == pytest.approx(v, rel=tol_vel), key
        assert abs(b["diastolic"]) < 1e-3 and b["peak_value"] == pytest.approx(b["amplitude"], abs=1e-3)
    assert res.rate_hz == pytest.approx(0.5, rel=1e-4)
    assert res.mean["rate_bpm"] == pytest.approx(30.0, rel=1e-4)
    assert res.stats["n_irregular"] == 0 and res.stats["interval_sd_s"] < 1e-3
    # velocities from the spline beat central differences by far at 30 fps (27 % low there)
    if fps == 30.0:
        central = np.gradient(tw.tension_kPa(t), 1 / fps).max()
        assert central < 0.8 * truth["max_contraction_velocity"]


def test_overlapping_twitches_at_1hz_within_a_quarter_frame():
    """At 1 Hz the decay tail (0.7 % of A) still lies under the next diastole: the diastolic
    level includes it, so RT90 and the amplitude come out slightly short (measured 0.22 frame)."""
    tw = HillTwitch(rate_hz=1.0, onset_s=0.1037, peak_kPa=2.0)
    t = np.arange(0.0, 4.0, 1 / FPS)
    res = detect_beats(tw.tension_kPa(t), FPS)
    truth = _truth(tw, 2.0)
    assert res.n_beats == 4 and res.n_complete == 4
    for key in ("time_to_peak_s", "rt50_s", "rt90_s", "duration_50_s", "contraction_time_s"):
        assert abs(res.mean[key] - truth[key]) < 0.3 / FPS, key
    assert res.mean["amplitude"] == pytest.approx(2.0, rel=0.005)


def test_timing_with_drift_noise_and_offset():
    tw = HillTwitch.from_metrics(0.10, 0.08, 0.17, rate_hz=1.5, onset_s=0.05, peak_kPa=1.0)
    t = np.arange(0.0, 3.0, 1 / FPS)
    rng = np.random.default_rng(0)
    x = 5.0 + tw.tension_kPa(t) + 0.15 * t + 0.002 * rng.standard_normal(t.size)  # offset + drift + noise
    res = detect_beats(x, FPS)
    truth = tw.metrics()
    assert res.n_beats == 5
    assert res.mean["rate_hz"] == pytest.approx(1.5, rel=0.01)
    assert res.mean["rt50_s"] == pytest.approx(truth["rt50_s"], abs=0.5 / FPS)
    assert res.mean["rt90_s"] == pytest.approx(truth["rt90_s"], abs=0.5 / FPS)
    # the onset threshold rises to 3 σ of the noise: TTP is shortened by at most ~2 frames here
    assert truth["time_to_peak_s"] - 2.5 / FPS < res.mean["time_to_peak_s"] <= truth["time_to_peak_s"] + 1 / FPS
    assert res.mean["amplitude"] == pytest.approx(1.0, rel=0.02)
    # the baseline follows the drift, and the diastolic level is the baseline at onset
    np.testing.assert_allclose(res.baseline[res.peaks], 5.0 + 0.15 * t[res.peaks], atol=0.02)
    for b in res.beats[1:]:
        assert b["diastolic"] == pytest.approx(5.0 + 0.15 * b["onset_s"], abs=0.02)


def test_intervals_rmssd_and_irregular_beats():
    """A premature beat (0.5 s after the previous) and its compensatory pause (1.1 s)."""
    tw = HillTwitch.from_metrics(0.08, 0.06, 0.12, rate_hz=0.0, peak_kPa=1.0)
    acts = np.array([0.2, 1.0, 1.8, 2.3, 3.4, 4.2])
    t = np.arange(0.0, 5.0, 1 / FPS)
    x = sum(tw.replace(onset_s=float(a)).tension_kPa(t) for a in acts)
    res = detect_beats(x, FPS)
    iv = np.diff(acts)
    assert res.n_beats == 6
    got = np.array([b["interval_s"] for b in res.beats])
    np.testing.assert_allclose(got[1:], iv, atol=1e-3)
    assert got[0] == pytest.approx(iv[0], abs=1e-3) and "next beat" in res.beats[0]["note"]
    assert res.beats[0]["rate_bpm"] == pytest.approx(60 / 0.8, rel=2e-3)
    assert [b["irregular"] for b in res.beats] == [False, False, False, True, True, False]
    st = res.stats
    assert st["interval_mean_s"] == pytest.approx(iv.mean(), abs=1e-3)
    assert st["interval_sd_s"] == pytest.approx(iv.std(ddof=1), abs=1e-3)
    assert st["rmssd_s"] == pytest.approx(np.sqrt(np.mean(np.diff(iv) ** 2)), abs=1e-3)
    assert st["rate_hz"] == pytest.approx(5 / 4.0, rel=1e-3)
    assert res.sd["interval_s"] == pytest.approx(iv.std(ddof=1), abs=1e-3)


def _pillar_trace(fps=FPS, kl=2.0, kr=3.0, al=4.0, ar=2.5, cl=0.3, cr=0.1):
    tw = HillTwitch(rate_hz=0.5, onset_s=0.1037, peak_kPa=1.0)
    t = np.arange(0.0, 6.0, 1 / fps)
    sh = tw.tension_kPa(t)
    return ForceTrace(time_s=t, deflection_left_um=cl + al * sh, deflection_right_um=cr + ar * sh,
                      stiffness_left_uN_per_um=kl, stiffness_right_uN_per_um=kr)


def test_force_metrics_work_stress_and_shortening():
    kl, kr, al, ar, cl, cr = 2.0, 3.0, 4.0, 2.5, 0.3, 0.1
    f = _pillar_trace(kl=kl, kr=kr, al=al, ar=ar, cl=cl, cr=cr)
    L0 = 1500.0
    res = detect_beats(f.force_uN, FPS, name="force_uN", unit="uN")
    add_shortening(res, L0 - f.deflection_left_um - f.deflection_right_um)
    p = BeatParams(tissue_thickness_um=300.0)
    area, how = cross_section_um2(p, 400.0)
    assert area == pytest.approx(math.pi / 4 * 400.0 * 300.0) and "ellipse" in how
    add_force_metrics(res, f, area)
    e = 0.002  # the onset lies at 0.2 % of the amplitude: the pillars' shape value there
    active = 0.5 * (kl * al + kr * ar)
    passive = 0.5 * (kl * cl + kr * cr)
    work = 0.5 * kl * ((cl + al) ** 2 - (cl + e * al) ** 2) + 0.5 * kr * ((cr + ar) ** 2 - (cr + e * ar) ** 2)
    fs = 100 * (al + ar) * (1 - e) / (L0 - cl - cr - e * (al + ar))
    assert res.n_complete == 3
    for b in res.beats:
        assert b["amplitude"] == pytest.approx(active, rel=1e-3)
        assert b["diastolic"] == pytest.approx(passive, abs=1e-3 * active)  # tail of the last beat: 0.02 %
        assert b["work_nJ"] == pytest.approx(1e-3 * work, rel=2e-3)
        assert b["fractional_shortening_pct"] == pytest.approx(fs, rel=2e-3)
        assert b["active_stress_mN_per_mm2"] == pytest.approx(1e3 * active / area, rel=1e-3)
        assert b["passive_stress_mN_per_mm2"] == pytest.approx(1e3 * b["diastolic"] / area, rel=1e-9)
        assert b["passive_stress_mN_per_mm2"] == pytest.approx(1e3 * passive / area, abs=1e-3 * 1e3 * active / area)
    assert res.mean["work_nJ"] == pytest.approx(1e-3 * work, rel=2e-3)
    # the rectangle and an entered area
    assert cross_section_um2(BeatParams(tissue_thickness_um=300.0, cross_section_shape="rectangle"), 400.0)[0] == 1.2e5
    assert cross_section_um2(BeatParams(cross_section_um2=5e4), None)[0] == 5e4
    assert cross_section_um2(BeatParams(), 400.0)[0] is None


def test_csv_units_mean_sd_rows_and_dict(tmp_path):
    f = _pillar_trace()
    res = detect_beats(f.force_uN, FPS, name="force_uN", unit="uN")
    add_force_metrics(res, f, 1e5)
    beats_to_csv(tmp_path / "beats.csv", res)
    rows = list(csv.reader((tmp_path / "beats.csv").open()))
    head = rows[0]
    assert "diastolic_force_uN" not in head  # the per-beat baseline at onset, not summary.json's lowest force
    for h in ("active_force_uN", "diastolic_force_at_onset_uN", "peak_force_uN", "max_contraction_velocity_uN_per_s",
              "rate_bpm", "interval_s", "rmssd_s", "active_stress_mN_per_mm2", "work_nJ", "signal", "note"):
        assert h in head, h
    unitless = {"beat", "signal", "complete", "irregular", "note"}
    for h in head:  # every other column names its unit
        assert h in unitless or h.rsplit("_", 1)[-1] in ("s", "hz", "bpm", "uN", "pct", "mm2", "nJ"), h
    assert len(rows) == 1 + res.n_beats + 2 and rows[-2][0] == "mean" and rows[-1][0] == "sd"
    col = {h: i for i, h in enumerate(head)}
    assert float(rows[1][col["rate_hz"]]) == pytest.approx(0.5, rel=1e-3)  # the first beat's rate is filled
    assert float(rows[-2][col["active_force_uN"]]) == pytest.approx(res.mean["amplitude"], rel=1e-5)
    assert float(rows[-2][col["rate_hz"]]) == pytest.approx(res.rate_hz, rel=1e-5)
    assert float(rows[-2][col["complete"]]) == pytest.approx(res.n_complete / res.n_beats)
    # a displacement signal: its own units, no force-only columns
    d = detect_beats(f.deflection_left_um, FPS, name="mean_displacement_um", unit="um")
    heads = [h for _, h in beat_columns(d)]
    assert "active_displacement_um" in heads and "max_relaxation_velocity_um_per_s" in heads
    assert "work_nJ" not in heads
    import json
    js = json.dumps(res.to_dict())  # serialisable (NaN → null)
    assert "NaN" not in js and set(res.to_dict()["beats"][0]) == set(BEAT_KEYS)


def test_fewer_than_two_beats_warns_and_marks_incomplete():
    tw = HillTwitch(rate_hz=0.0, onset_s=0.05)
    t = np.arange(0.0, 0.3, 1 / FPS)  # the single twitch is cut before RT90
    with pytest.warns(BeatWarning):
        res = detect_beats(tw.tension_kPa(t), FPS)
    assert res.n_beats == 1 and res.n_complete == 0
    assert np.isnan(res.mean["rt90_s"]) and np.isnan(res.rate_hz)
    assert "only one beat" in res.beats[0]["note"]


def test_flat_signal_has_no_beats(tmp_path):
    with pytest.warns(BeatWarning):
        res = detect_beats(np.ones(200), FPS)
    assert res.n_beats == 0
    beats_to_csv(tmp_path / "b.csv", res)
    assert len((tmp_path / "b.csv").read_text().splitlines()) == 1  # header only


def test_bad_input():
    with pytest.raises(MetadataError, match="frame rate") as e:  # missing: MetadataError
        detect_beats(np.zeros(50), None)
    assert e.value.param == "fps"
    with pytest.raises(InputError, match="frame rate") as e:  # invalid: InputError
        detect_beats(np.zeros(50), -3.0)
    assert e.value.param == "fps"
    with pytest.raises(InputError):
        detect_beats([1.0, 2.0], FPS)
    with pytest.raises(InputError, match="cross_section_shape"):
        BeatParams(cross_section_shape="square")
    with pytest.raises(InputError, match="tissue_thickness_um"):
        BeatParams(tissue_thickness_um=-3.0)
    assert BeatParams.from_dict(BeatParams(tissue_thickness_um=200.0).to_dict()).tissue_thickness_um == 200.0


# -- real data ------------------------------------------------------------------------------------

@pytest.mark.realdata
@pytest.mark.slow
def test_real_movie_force_beats_consistent(shared_data):
    """Pillar force of the real movie (pillars only, no flow): the metrics agree with direct
    computations from the same trace."""
    import tifffile

    from napari_eht_vp.core.pillars import PillarParams, force_trace, pillar_points_from_mask, track_pillars
    from napari_eht_vp.core.video import read_video

    v = read_video(shared_data / "microbundle_real_100f.tif")
    pts, radius = pillar_points_from_mask(tifffile.imread(shared_data / "microbundle_real_100f_pillars.tif"))
    pp = PillarParams(**pts, radius_px=radius, stiffness_uN_per_um=2.677)
    fps = 30.0
    # rest frame 69: what run_track chooses automatically on this movie (summary reference_frame)
    pt = track_pillars(v.data, pp, reference=69, fps=fps, pixel_size_um=4.0)
    f = force_trace(pt, pp)
    with warnings.catch_warnings():
        warnings.simplefilter("error", BeatWarning)
        res = detect_beats(f.force_uN, fps, name="force_uN", unit="uN")
    L0 = float(np.hypot(*(pt.centers_rest_px[1] - pt.centers_rest_px[0]))) * 4.0
    add_shortening(res, L0 - f.deflection_left_um - f.deflection_right_um)
    add_force_metrics(res, f, None)
    t = f.time_s
    assert res.n_beats == 4 and res.n_complete == 4 and res.stats["n_irregular"] == 0
    pk = np.array([b["peak_s"] for b in res.beats])
    assert res.rate_hz == pytest.approx(3 / (pk[-1] - pk[0]))
    assert 1.1 < res.rate_hz < 1.4 and res.stats["interval_sd_s"] < 0.05 * res.stats["interval_mean_s"]
    for b in res.beats:
        i = int(np.argmin(np.abs(t - b["peak_s"])))
        # the spline peak lies within a frame of the sampled maximum, its amplitude within 2 %
        assert abs(b["peak_s"] - t[i]) <= 1 / fps
        assert b["peak_value"] == pytest.approx(f.force_uN[i], rel=0.02)
        # work = Σ ½ k (δ_peak² − δ_onset²) for linear pillars, from the sampled deflections at the
        # frame of the maximum (between frames the peak is higher: ours may only be larger)
        d_on = [np.interp(b["onset_s"], t, d) for d in (f.deflection_left_um, f.deflection_right_um)]
        d_pk = [d[i] for d in (f.deflection_left_um, f.deflection_right_um)]
        w = 1e-3 * sum(0.5 * 2.677 * (p ** 2 - o ** 2) for p, o in zip(d_pk, d_on))
        assert w * 0.995 < b["work_nJ"] < w * 1.03, (b["work_nJ"], w)
        # shortening = both deflections over the pillar distance
        fs = 100 * (sum(d_pk) - sum(d_on)) / (L0 - sum(d_on))
        assert fs * 0.995 < b["fractional_shortening_pct"] < fs * 1.03, (b["fractional_shortening_pct"], fs)
        # RT50 from the raw samples (linear interpolation) within a frame
        amp = b["amplitude"]
        y = f.force_uN - np.interp(t, t, res.baseline)
        j = i + int(np.flatnonzero(y[i:] <= 0.5 * amp)[0])
        t50 = t[j - 1] + (y[j - 1] - 0.5 * amp) / (y[j - 1] - y[j]) / fps
        assert abs((t50 - b["peak_s"]) - b["rt50_s"]) < 1 / fps
