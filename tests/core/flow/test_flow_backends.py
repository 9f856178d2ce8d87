"""Endpoint error of every backend on exact synthetic motion."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import FlowParams, TVL1Params, compute_flow

SHAPE = (96, 192)


def _pair(synth, texture, peak, **kw):
    m = synth.bump_motion(SHAPE, peak, **kw)
    return synth.render(texture, SHAPE), synth.render(texture, SHAPE, m), synth.true_flow(m, SHAPE)


@pytest.mark.parametrize("method, peak, tol_rms", [
    ("tvl1", 0.4, 0.02), ("tvl1", 5.0, 0.03),
    ("dis", 0.4, 0.03), ("dis", 5.0, 0.06),
    ("farneback", 0.4, 0.03), ("farneback", 5.0, 0.10),
])
def test_endpoint_error(synth, texture, method, peak, tol_rms):
    I0, I1, T = _pair(synth, texture, peak)
    flow = compute_flow(I0, I1, FlowParams(method=method))
    assert flow.shape == SHAPE + (2,) and flow.dtype == np.float32
    rms, _ = synth.epe_stats(flow, T)
    print(f"{method} peak {peak} px: RMS EPE {rms:.4f} px")
    assert rms < tol_rms


def test_channel_order_is_dy_dx(synth, texture):
    # pure vertical translation: dy = 2.3, dx = 0 (checks the OpenCV (dx, dy) conversion)
    m = synth.bump_motion(SHAPE, 0.0, shift=(2.3, -0.7))
    I0, I1 = synth.render(texture, SHAPE), synth.render(texture, SHAPE, m)
    for method in ("tvl1", "dis", "farneback"):
        f = compute_flow(I0, I1, FlowParams(method=method))
        med = np.median(f[16:-16, 16:-16].reshape(-1, 2), axis=0)
        np.testing.assert_allclose(med, [2.3, -0.7], atol=0.05, err_msg=method)


def test_bad_inputs(synth, texture):
    I0 = synth.render(texture, SHAPE)
    with pytest.raises(InputError, match="same shape"):
        compute_flow(I0, I0[:-1], FlowParams())
    with pytest.raises(InputError, match="init"):
        compute_flow(I0, I0, FlowParams(), init=np.zeros((3, 3, 2)))
    bad = I0.copy()
    bad[3, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        compute_flow(I0, bad, FlowParams(method="dis"))
