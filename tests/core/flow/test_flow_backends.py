"""Endpoint error of every backend on exact synthetic motion (ground truth analytic)."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import FlowParams, TVL1Params, compute_flow

SHAPE = (96, 448)  # ROI-like; 15 px peak ⇒ peak axial strain ≈ 17 %
# cold starts up to 15 px need a deeper pyramid than the study's 5 levels × 0.8 on this
# fine texture (wavelengths 5–40 px); iter_flows reaches such displacements by warm starts
DEEP = TVL1Params(n_scales=8)


def _pair(synth, texture, motion):
    return synth.render(texture, SHAPE), synth.render(texture, SHAPE, motion), synth.true_flow(motion, SHAPE)


@pytest.mark.parametrize("method, peak, tol_rms", [
    ("tvl1", 0.4, 0.015), ("tvl1", 5.0, 0.02), ("tvl1", 10.0, 0.025), ("tvl1", 15.0, 0.03),
    ("dis", 0.4, 0.02), ("dis", 5.0, 0.05), ("dis", 15.0, 0.12),
    ("farneback", 0.4, 0.02), ("farneback", 5.0, 0.08), ("farneback", 8.0, 0.12),  # cold capture of 15 px fails on a 96 px high box
])
def test_endpoint_error_contraction(synth, texture, method, peak, tol_rms):
    I0, I1, T = _pair(synth, texture, synth.contraction_motion(SHAPE, peak))
    flow = compute_flow(I0, I1, FlowParams(method=method, tvl1=DEEP))
    assert flow.shape == SHAPE + (2,) and flow.dtype == np.float32
    rms, mx = synth.epe_stats(flow, T)
    print(f"{method} contraction peak {peak} px: RMS EPE {rms:.4f} px, max {mx:.3f} px")
    assert rms < tol_rms


@pytest.mark.parametrize("peak", [5.0, 10.0])
def test_tvl1_endpoint_error_bump(synth, texture, peak):
    # a localised Gaussian bump (curved field): the hardest case for TV (peaks get flattened)
    I0, I1, T = _pair(synth, texture, synth.bump_motion(SHAPE, peak, sigma=(32, 60)))
    rms, mx = synth.epe_stats(compute_flow(I0, I1, FlowParams(tvl1=DEEP)), T)
    print(f"tvl1 bump peak {peak} px: RMS EPE {rms:.4f} px, max {mx:.3f} px")
    assert rms < 0.03


def test_study_pyramid_capture_range(synth, texture):
    # the study's settings (5 levels, step 0.8) recover 5 px from a cold start
    I0, I1, T = _pair(synth, texture, synth.contraction_motion(SHAPE, 5.0))
    rms, _ = synth.epe_stats(compute_flow(I0, I1, FlowParams()), T)
    assert rms < 0.02


def test_channel_order_is_dy_dx(synth, texture):
    # pure translation dy = 2.3, dx = −0.7 (checks the OpenCV (dx, dy) conversion)
    m = synth.bump_motion(SHAPE, 0.0, shift=(2.3, -0.7))
    I0, I1 = synth.render(texture, SHAPE), synth.render(texture, SHAPE, m)
    for method in ("tvl1", "dis", "farneback"):
        f = compute_flow(I0, I1, FlowParams(method=method))
        med = np.median(f[16:-16, 16:-16].reshape(-1, 2), axis=0)
        np.testing.assert_allclose(med, [2.3, -0.7], atol=0.03, err_msg=method)


def test_normalisation_invariance(synth, texture):
    # minmax normalisation: an affine intensity change of both images gives the same flow
    I0, I1, _ = _pair(synth, texture, synth.contraction_motion(SHAPE, 3.0))
    f1 = compute_flow(I0, I1)
    f2 = compute_flow(3.0 * I0 + 1000.0, 3.0 * I1 + 1000.0)
    assert np.abs(f1 - f2).max() < 1e-3


def test_opencv_warm_start_is_used(synth, texture):
    I0, I1, T = _pair(synth, texture, synth.contraction_motion(SHAPE, 10.0))
    # Farnebäck cannot find 10 px on a 96 px high box alone, but can from a near initial flow
    p = FlowParams(method="farneback")
    cold, _ = synth.epe_stats(compute_flow(I0, I1, p), T)
    warm, _ = synth.epe_stats(compute_flow(I0, I1, p, init=T + 0.5), T)
    print(f"farneback 10 px: cold RMS {cold:.3f} px, warm {warm:.3f} px")
    assert warm < 0.15 and cold > 1.0
    # DIS accepts the warm start (initial field) without losing accuracy
    pd = FlowParams(method="dis")
    assert synth.epe_stats(compute_flow(I0, I1, pd, init=T), T)[0] < 0.08


def test_bad_inputs(synth, texture):
    I0 = synth.render(texture, SHAPE)
    with pytest.raises(InputError, match="same shape"):
        compute_flow(I0, I0[:-1], FlowParams())
    with pytest.raises(InputError, match="init"):
        compute_flow(I0, I0, FlowParams(), init=np.zeros((3, 3, 2)))
    with pytest.raises(InputError, match="small"):
        compute_flow(I0[:3, :3], I0[:3, :3], FlowParams())
    with pytest.raises(InputError, match="FlowParams"):
        compute_flow(I0, I0, {"method": "tvl1"})
    bad = I0.copy()
    bad[3, 3] = np.nan
    for method in ("tvl1", "dis", "farneback"):
        with pytest.raises(InputError, match="NaN"):
            compute_flow(I0, bad, FlowParams(method=method))
