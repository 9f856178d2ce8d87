"""Beat detection and twitch metrics (core/beats.py) against the analytic Hill twitch."""

import numpy as np
import pytest

from napari_eht_vp.core.beats import BEAT_COLUMNS, BeatParams, BeatWarning, beats_to_csv, detect_beats
from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.twitch import HillTwitch

FPS = 100.0


def _fine_metrics(tw: HillTwitch):
    """FWHM and max upstroke/relaxation slope of one twitch from a 10 µs grid (ground truth)."""
    s = np.arange(0.0, 1.0, 1e-5)
    f = tw.peak_kPa * tw.shape(s)
    i = int(np.argmax(f))
    half = f >= 0.5 * f[i]
    fwhm = s[half][-1] - s[half][0]
    g = np.gradient(f, s)
    return fwhm, g.max(), -g.min()


@pytest.mark.parametrize("onset", [0.1, 0.1037, 0.1071])  # activation on and between frames
def test_hill_twitch_timing_within_one_frame(onset):
    tw = HillTwitch(rate_hz=1.0, onset_s=onset, peak_kPa=2.0)
    t = np.arange(0.0, 4.0, 1 / FPS)
    res = detect_beats(tw.tension_kPa(t), FPS)
    truth = tw.metrics()
    assert res.n_beats == 4 and res.n_complete == 4
    frame = 1.0 / FPS
    for b in res.beats:
        assert abs(b["time_to_peak_s"] - truth["time_to_peak_s"]) < frame
        assert abs(b["rt50_s"] - truth["rt50_s"]) < frame
        assert abs(b["rt90_s"] - truth["rt90_s"]) < frame
        assert abs(b["onset_s"] - (onset + b["beat"])) < frame
        assert b["amplitude"] == pytest.approx(2.0, rel=0.01)
    assert res.rate_hz == pytest.approx(1.0, rel=1e-3)
    fwhm, vmax, vmin = _fine_metrics(tw)
    assert res.mean["fwhm_s"] == pytest.approx(fwhm, abs=frame / 2)
    assert res.mean["max_contraction_velocity"] == pytest.approx(vmax, rel=0.05)
    assert res.mean["max_relaxation_velocity"] == pytest.approx(vmin, rel=0.05)


def test_timing_with_drift_noise_and_offset():
    tw = HillTwitch.from_metrics(0.10, 0.08, 0.17, rate_hz=1.5, onset_s=0.05, peak_kPa=1.0)
    t = np.arange(0.0, 3.0, 1 / FPS)
    rng = np.random.default_rng(0)
    x = 5.0 + tw.tension_kPa(t) + 0.15 * t + 0.002 * rng.standard_normal(t.size)  # offset + drift + noise
    res = detect_beats(x, FPS)
    truth = tw.metrics()
    assert res.n_beats == 5
    assert res.mean["rate_hz"] == pytest.approx(1.5, rel=0.01)
    assert res.mean["rt50_s"] == pytest.approx(truth["rt50_s"], abs=1 / FPS)
    assert res.mean["rt90_s"] == pytest.approx(truth["rt90_s"], abs=1 / FPS)
    # the onset threshold rises to 3 σ of the noise: TTP is shortened by at most ~2 frames here
    assert truth["time_to_peak_s"] - 2.5 / FPS < res.mean["time_to_peak_s"] <= truth["time_to_peak_s"] + 1 / FPS
    assert res.mean["amplitude"] == pytest.approx(1.0, rel=0.02)
    # the baseline follows the drift
    np.testing.assert_allclose(res.baseline[res.peaks], 5.0 + 0.15 * t[res.peaks], atol=0.02)


def test_low_frame_rate_real_like():
    tw = HillTwitch.from_metrics(0.15, 0.12, 0.25, rate_hz=1.2, onset_s=0.2)
    t = np.arange(100) / 30.0
    res = detect_beats(tw.tension_kPa(t), 30.0)
    assert res.n_beats == 4
    assert res.rate_hz == pytest.approx(1.2, rel=0.01)
    assert abs(res.mean["rt50_s"] - 0.12) < 1 / 30.0


def test_fewer_than_two_beats_warns_and_marks_incomplete():
    tw = HillTwitch(rate_hz=0.0, onset_s=0.05)
    t = np.arange(0.0, 0.3, 1 / FPS)  # the single twitch is cut before RT90
    with pytest.warns(BeatWarning):
        res = detect_beats(tw.tension_kPa(t), FPS)
    assert res.n_beats == 1 and res.n_complete == 0
    assert np.isnan(res.mean["rt90_s"]) and np.isnan(res.rate_hz)


def test_flat_signal_has_no_beats():
    with pytest.warns(BeatWarning):
        res = detect_beats(np.ones(200), FPS)
    assert res.n_beats == 0


def test_bad_input():
    with pytest.raises(InputError, match="--fps"):
        detect_beats(np.zeros(50), None)
    with pytest.raises(InputError):
        detect_beats([1.0, 2.0], FPS)


def test_csv_and_dict(tmp_path):
    tw = HillTwitch(rate_hz=2.0, onset_s=0.05)
    t = np.arange(0.0, 2.0, 1 / FPS)
    res = detect_beats(tw.tension_kPa(t), FPS, BeatParams(prominence_fraction=0.5), name="force_uN", unit="uN")
    beats_to_csv(tmp_path / "beats.csv", [res])
    lines = (tmp_path / "beats.csv").read_text().splitlines()
    assert lines[0].split(",") == list(BEAT_COLUMNS)
    assert len(lines) == 1 + res.n_beats
    d = res.to_dict()
    assert d["n_beats"] == res.n_beats and d["unit"] == "uN"
    import json
    json.dumps(d)  # serialisable (NaN → null)
