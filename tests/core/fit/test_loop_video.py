"""End to end: model-driven synthetic video → TV-L1 tracking → closed loop.

The recording is rendered by the synthetic generator with the network model as its
displacement source (7 × 24 nodes, an undeclared effect), tracked exactly like
``eht-vp track`` (5 × 16 VP grid, pillar tracking, force), and the loop must name the effect.
The tracking error (spatially smooth flow errors, pillar tracking noise) is the realistic
noise here. Each case takes ~40–60 s (render, flow over 100 frames, loop).
"""

from __future__ import annotations

import pytest

from napari_eht_vp.core.fit import run_loop

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("magnitude, seed", [(1.0, 1), (1.0, 2), (1.6, 3)])
@pytest.mark.parametrize("effect", ["regional_contractility", "activation_delay", "pillar_asymmetry", "rigid_drift"])
def test_video_pipeline_loop_names_the_effect(effect, magnitude, seed):
    from napari_eht_vp.cli.demo import make_sample
    from napari_eht_vp.core.particles import GridParams
    from napari_eht_vp.core.pillars import PillarParams
    from napari_eht_vp.core.pipeline import run_track

    rec, k = make_sample(effect, seed=seed, n_beats=2, magnitude=magnitude)
    pts = rec.params.pillar_points()
    res = run_track(rec.video, roi=rec.params.roi_polygon(), grid=GridParams(rows=5, cols=16),
                    pillars=PillarParams(left=pts["left"], right=pts["right"], stiffness_uN_per_um=k))
    rep = run_loop(res.run)
    assert rep.effects_added[:1] == [effect], rep.verdict
    # tracking error (smooth flow errors) sets a floor well above the per-sample noise: the
    # held-out gain is 20–90 % depending on the effect, never the 3× of the track-free tests
    assert rep.heldout_rms_after_um < 0.85 * rep.heldout_rms_before_um
    assert rep.rms_after_um < rep.rms_before_um
