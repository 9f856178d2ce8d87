import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.twitch import HillTwitch, TraceTwitch


def test_default_twitch_matches_hipsc_timings():
    m = HillTwitch().metrics()
    assert m["time_to_peak_s"] == pytest.approx(0.130, abs=0.002)
    assert m["rt50_s"] == pytest.approx(0.110, abs=0.002)
    assert m["rt90_s"] == pytest.approx(0.230, abs=0.002)


def test_periodic_tension_peaks_and_rate():
    tw = HillTwitch(peak_kPa=2.0, rate_hz=1.5, onset_s=0.05)
    t = np.arange(0, 3.0, 1e-4)
    f = tw.tension_kPa(t)
    assert f.max() == pytest.approx(2.0, rel=5e-3)  # tails of earlier beats add a little
    assert f[t < 0.05].max() == 0.0
    # peaks at onset + k/rate + time to peak
    from scipy.signal import find_peaks

    peaks, _ = find_peaks(f, prominence=1.0)
    np.testing.assert_allclose(np.diff(t[peaks]), 1 / 1.5, atol=2e-4)
    assert t[peaks[0]] == pytest.approx(0.05 + tw.metrics()["time_to_peak_s"], abs=2e-4)


def test_sigmoidal_onset():
    # a Hill rise starts with zero slope (a difference of exponentials does not)
    tw = HillTwitch(rate_hz=0, onset_s=0.0)
    t = np.array([1e-4, 2e-4])
    f = tw.tension_kPa(t)
    assert f[1] / f[0] == pytest.approx(2**3, rel=0.01)


def test_from_metrics_round_trip():
    tw = HillTwitch.from_metrics(0.15, 0.12, 0.26)
    m = tw.metrics()
    assert m["time_to_peak_s"] == pytest.approx(0.15, abs=1e-3)
    assert m["rt50_s"] == pytest.approx(0.12, abs=1e-3)
    assert m["rt90_s"] == pytest.approx(0.26, abs=1e-3)


def test_delay_broadcasts_per_element():
    tw = HillTwitch(rate_hz=0, onset_s=0.0)
    t = np.linspace(0, 0.5, 51)
    f = tw.tension_kPa(t, delay_s=np.array([[0.0], [0.1]]))
    assert f.shape == (2, 51)
    np.testing.assert_allclose(f[1, 10:], f[0, :-10], atol=1e-12)


def test_params_round_trip_and_validation():
    tw = HillTwitch(peak_kPa=1.2, rate_hz=0.8)
    assert HillTwitch.from_dict(tw.to_dict()) == tw
    with pytest.raises(InputError, match="unknown parameter"):
        HillTwitch.from_dict({"peak": 1})
    with pytest.raises(InputError):
        HillTwitch(rise_s=-1)


def test_trace_twitch_from_csv(tmp_path):
    p = tmp_path / "trace.csv"
    p.write_text("time_s,tension_kPa\n0,0\n0.1,1\n0.2,0\n")
    tr = TraceTwitch.from_csv(p)
    np.testing.assert_allclose(tr.tension_kPa([0.05, 0.1, 0.3]), [0.5, 1.0, 0.0])
    bad = tmp_path / "bad.csv"
    bad.write_text("t,v\n0,0\n1,1\n")
    with pytest.raises(InputError, match="time_s,tension_kPa"):
        TraceTwitch.from_csv(bad)
