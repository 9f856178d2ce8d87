"""SimResult.to_tracks: a missing calibration is a MetadataError, a bad one an InputError, both naming the parameter."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.model import ModelParams, Network, simulate


@pytest.fixture(scope="module")
def result():
    return simulate(Network.rectangular(2, 4, 400.0, 100.0), ModelParams(), np.arange(10) / 50.0)


def test_to_tracks_converts_with_the_given_calibration(result):
    tr = result.to_tracks(2.0)
    assert tr.fps == pytest.approx(50.0)
    np.testing.assert_allclose(tr.positions_px, result.positions_um / 2.0)


@pytest.mark.parametrize("bad", [None, 0.0, -1.0, float("nan")])
def test_to_tracks_refuses_a_missing_or_bad_pixel_size(result, bad):
    cls = MetadataError if bad is None else InputError
    with pytest.raises(cls) as e:
        result.to_tracks(bad)
    assert e.value.param == "pixel_size_um" and "--" not in str(e.value)


def test_to_tracks_refuses_a_bad_frame_rate(result):
    with pytest.raises(InputError) as e:
        result.to_tracks(2.0, fps=0.0)
    assert e.value.param == "fps"
