import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import DISParams, FarnebackParams, FlowParams, TVL1Params


def test_round_trip_uses_lambda_name():
    p = FlowParams(method="dis", tvl1=TVL1Params(lambda_=0.15, n_scales=6), reference_frame=3)
    d = p.to_dict()
    assert d["tvl1"]["lambda"] == 0.15 and "lambda_" not in d["tvl1"]
    q = FlowParams.from_dict(d)
    assert q == p and q.tvl1.lambda_ == 0.15 and q.reference_frame == 3


def test_defaults_are_the_study_settings():
    p = TVL1Params()
    assert (p.lambda_, p.n_scales, p.zoom_factor, p.tau, p.theta) == (0.1, 5, 0.8, 0.25, 0.3)


@pytest.mark.parametrize("kwargs", [dict(tau=-0.1), dict(tau=0.3), dict(n_scales=0), dict(n_scales=2.5),
                                    dict(lambda_=0), dict(theta=-1), dict(zoom_factor=1.0),
                                    dict(zoom_factor=0), dict(n_warps=0), dict(epsilon=-1),
                                    dict(max_iterations=0), dict(normalization="zscore"),
                                    dict(warm_n_scales=0)])
def test_tvl1_validation(kwargs):
    with pytest.raises(InputError):
        TVL1Params(**kwargs)


@pytest.mark.parametrize("kwargs", [dict(method="lk"), dict(mode="sliding"), dict(reference_frame=-1),
                                    dict(roi_margin_px=-2)])
def test_flow_params_validation(kwargs):
    with pytest.raises(InputError, match="FlowParams"):
        FlowParams(**kwargs)


def test_other_validation():
    with pytest.raises(InputError, match="preset"):
        DISParams(preset="slow")
    with pytest.raises(InputError):
        DISParams(patch_size=0)
    with pytest.raises(InputError):
        FarnebackParams(pyr_scale=1.5)
    with pytest.raises(InputError, match="unknown"):
        FlowParams.from_dict({"method": "tvl1", "lamda": 0.1})
    with pytest.raises(InputError, match="either"):
        TVL1Params.from_dict({"lambda": 0.1, "lambda_": 0.2})
