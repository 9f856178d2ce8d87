"""Our λ (0–255 images) ↔ scikit-image's ``attachment`` (0–1 images): attachment = 255·λ."""

import numpy as np
import pytest

from napari_eht_vp.core.flow import FlowParams, TVL1Params, compute_flow

registration = pytest.importorskip("skimage.registration")
SHAPE = (64, 128)


def _rms(a, b):
    return float(np.sqrt(((a - b)[10:-10, 10:-10] ** 2).sum(-1).mean()))


def test_attachment_is_255_lambda(synth, texture):
    m = synth.bump_motion(SHAPE, 3.0)
    I0, I1 = synth.render(texture, SHAPE), synth.render(texture, SHAPE, m)
    T = synth.true_flow(m, SHAPE)
    lo, hi = min(I0.min(), I1.min()), max(I0.max(), I1.max())
    J0, J1 = ((I0 - lo) / (hi - lo)).astype(np.float32), ((I1 - lo) / (hi - lo)).astype(np.float32)

    def ours(lam):  # settings close to scikit-image's: step 0.5, no median filter, converged
        p = TVL1Params(lambda_=lam, zoom_factor=0.5, n_scales=3, median_filtering=False, n_warps=10,
                       epsilon=0.001, max_iterations=1000)
        return compute_flow(I0, I1, FlowParams(tvl1=p))

    def sk(attachment):
        f = registration.optical_flow_tvl1(J0, J1, attachment=attachment, tightness=0.3, num_warp=10,
                                           num_iter=100, tol=1e-8)
        return np.moveaxis(f, 0, -1)

    # weak data term (λ = 0.005): the regularisation visibly shapes the result, so the
    # correspondence is testable; scikit-image with attachment = 255 λ matches our λ best
    lam = 0.005
    s = sk(255 * lam)
    d_same, d_less, d_more = _rms(s, ours(lam)), _rms(s, ours(lam / 3)), _rms(s, ours(lam * 3))
    print(f"skimage(attachment={255 * lam}) vs ours: λ {d_same:.3f}, λ/3 {d_less:.3f}, 3λ {d_more:.3f} px RMS")
    assert d_same < 0.6 * min(d_less, d_more)
    # the study's λ = 0.1 passed literally as attachment is 255× too weak: badly smoothed flow
    wrong = _rms(sk(0.1), T)
    right = _rms(sk(25.5), T)
    print(f"attachment 0.1: RMS EPE {wrong:.3f} px; attachment 25.5: {right:.3f} px")
    assert wrong > 0.3 > 0.1 > right
