"""Warm start of TV-L1: same answer as a cold start, with less work."""

import numpy as np
import pytest

from napari_eht_vp.core.flow import FlowParams, TVL1Params, compute_flow

SHAPE = (96, 448)


@pytest.mark.parametrize("peak, step", [(6.0, 1.5), (12.0, 3.0)])
def test_warm_start_matches_cold(synth, texture, peak, step):
    m = synth.contraction_motion(SHAPE, peak)
    I0, I1 = synth.render(texture, SHAPE), synth.render(texture, SHAPE, m)
    T = synth.true_flow(m, SHAPE)
    p = FlowParams(tvl1=TVL1Params(n_scales=8))
    cold_info, warm_info = {}, {}
    cold = compute_flow(I0, I1, p, info=cold_info)
    # warm start from the previous frame's solution: the same motion with a smaller amplitude
    prev = compute_flow(I0, synth.render(texture, SHAPE, synth.contraction_motion(SHAPE, peak - step)), p)
    warm = compute_flow(I0, I1, p, init=prev, info=warm_info)
    inner = (slice(12, -12), slice(12, -12))
    diff_rms = float(np.sqrt((np.sum((warm - cold) ** 2, -1)[inner]).mean()))
    rms_cold, _ = synth.epe_stats(cold, T)
    rms_warm, _ = synth.epe_stats(warm, T)
    print(f"peak {peak} px, step {step} px: cold RMS {rms_cold:.4f} ({cold_info['iterations']} it, "
          f"work {cold_info['work']:.0f}), warm RMS {rms_warm:.4f} ({warm_info['iterations']} it, "
          f"work {warm_info['work']:.0f}), warm−cold RMS {diff_rms:.4f} px")
    assert diff_rms < 0.01
    assert rms_warm < rms_cold + 0.005
    assert warm_info["warm_start"] and not cold_info["warm_start"]
    assert warm_info["scales"] == 3 and cold_info["scales"] == 8
    assert warm_info["iterations"] < 0.5 * cold_info["iterations"]
    assert warm_info["work"] < cold_info["work"]


def test_warm_start_from_truth_converges_fast(synth, texture):
    m = synth.contraction_motion(SHAPE, 8.0)
    I0, I1 = synth.render(texture, SHAPE), synth.render(texture, SHAPE, m)
    T = synth.true_flow(m, SHAPE)
    info = {}
    f = compute_flow(I0, I1, FlowParams(), init=T, info=info)
    assert synth.epe_stats(f, T)[0] < 0.02
    assert info["iterations"] < 120
