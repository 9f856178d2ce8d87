"""TV-L1 over a synthetic EHT recording (core/synthetic.py) against its ground truth."""

import numpy as np
import pytest
from scipy import ndimage

from napari_eht_vp.core.flow import FlowParams, bbox_from_points, iter_flows, sample_flow

synthetic = pytest.importorskip("napari_eht_vp.core.synthetic")


@pytest.mark.parametrize("peak_px", [2.0, 8.0])
def test_reference_flow_tracks_tissue_points(peak_px):
    from napari_eht_vp.core.twitch import HillTwitch
    p = synthetic.SyntheticParams(shape_yx=(120, 300), n_frames=16, fps=50.0, seed=1)
    rec = synthetic.generate(p, synthetic.AnalyticContraction(
        p, peak_displacement_px=peak_px, twitch=HillTwitch(rate_hz=2.5, onset_s=0.04)))
    fp = FlowParams()
    box = bbox_from_points(p.roi_polygon(), p.shape_yx, fp.roi_margin_px)
    # tissue points ≥ 6 px inside the tissue edge; "deep" ones ≥ 12 px (near the edge the
    # axial flow is biased towards the static background: the fibre-like speckle is elongated
    # along the axis, so axial motion is weakly constrained there (aperture problem))
    dist = ndimage.distance_transform_edt(p.tissue_mask())
    yy, xx = np.mgrid[0:p.shape_yx[0]:4, 0:p.shape_yx[1]:4]
    keep = (dist[yy, xx] >= 6) & (xx > box[2] + 8) & (xx < box[3] - 8)
    pts = np.column_stack([yy[keep], xx[keep]]).astype(float)
    deep = dist[yy, xx][keep] >= 12
    truth = rec.truth.positions_px(pts)            # (T, N, 2)
    info = {}
    err = np.zeros(p.n_frames)
    err_deep = np.zeros(p.n_frames)
    origin = np.array([box[0], box[2]], float)
    for t, flow in iter_flows(rec.frames, fp, bbox=box, reference=0, info=info):
        est = pts + sample_flow(flow, pts - origin)
        e2 = np.sum((est - truth[t]) ** 2, -1)
        err[t] = np.sqrt(e2.mean())
        err_deep[t] = np.sqrt(e2[deep].mean())
    disp = np.abs(truth - truth[0]).max()
    print(f"synthetic EHT, peak {peak_px} px (max point displacement {disp:.2f} px): RMS point error per frame "
          f"max {err.max():.4f} px (≥ 12 px from the edge: {err_deep.max():.4f} px); box {box}")
    assert info["reference_frame"] == 0
    assert err_deep.max() < 0.05
    assert err.max() < 0.03 + 0.01 * peak_px
