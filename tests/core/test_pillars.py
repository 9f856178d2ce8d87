"""Pillar tracking, deflection and force (core/pillars.py) against synthetic ground truth."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.pillars import (AUTO_METHOD, NoStiffnessWarning, PillarParams, estimate_pillar_radius,
                                        force_trace, pillar_points_from_mask, pillar_stiffness_from_geometry,
                                        track_pillars)
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch

K = 2.677  # µN/µm


def _recording(peak_px, noise=0.003, seed=3, n_frames=40):
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=n_frames, fps=100.0, noise_sigma=noise, seed=seed)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    return generate(sp, AnalyticContraction(sp, peak_displacement_px=peak_px, twitch=tw))


@pytest.fixture(scope="module", params=[1.5, 6.0])
def rec(request):
    return _recording(request.param)


def test_auto_is_template():
    assert PillarParams().resolved_method() == AUTO_METHOD == "template"


def test_template_force_within_3_percent(rec):
    sp = rec.params
    pp = PillarParams(**sp.pillar_points(), stiffness_uN_per_um=K)
    pt = track_pillars(rec.frames, pp, reference=0, fps=sp.fps, pixel_size_um=sp.pixel_size_um)
    assert pt.method == "template"
    # the automatic disc stays on the pillar top, inside its edge
    assert 0.6 * sp.pillar_radius_px < pt.radius_px["left"] < sp.pillar_radius_px
    f = force_trace(pt, pp)
    truth = rec.truth.force_uN(K)
    peak_true = truth.force_uN.max()
    assert abs(f.force_uN.max() - peak_true) / peak_true < 0.03
    for side in ("left", "right"):
        got = getattr(f, f"force_{side}_uN")
        want = getattr(truth, f"force_{side}_uN")
        assert abs(got.max() - want.max()) / want.max() < 0.03
        # the whole trace, not only the peak: error a small fraction of the peak
        assert np.abs(got - want).max() < 0.03 * want.max()
    # sub-pixel precision of the deflection itself (px)
    dl, dr = rec.truth.inward_deflection_px()
    err = np.concatenate([pt.deflection_px[:, 0] - dl, pt.deflection_px[:, 1] - dr])
    assert float(np.sqrt((err ** 2).mean())) < 0.01
    # inward positive at the peak of the twitch
    assert pt.deflection_px[:, 0].max() > 0 and pt.deflection_px[:, 1].max() > 0


def test_flow_method_is_less_precise_but_close(rec):
    sp = rec.params
    pp = PillarParams(**sp.pillar_points(), method="flow")
    pt = track_pillars(rec.frames, pp, reference=0, fps=sp.fps, pixel_size_um=sp.pixel_size_um,
                       flow_params=FlowParams(method="dis"))
    dl, _ = rec.truth.inward_deflection_px()
    assert abs(pt.deflection_px[:, 0].max() - dl.max()) / dl.max() < 0.05


def test_phase_method_runs_and_has_the_right_sign(rec):
    sp = rec.params
    pp = PillarParams(**sp.pillar_points(), method="phase", radius_px=0.5 * sp.pillar_radius_px)
    pt = track_pillars(rec.frames, pp, reference=0, fps=sp.fps, pixel_size_um=sp.pixel_size_um)
    dl, _ = rec.truth.inward_deflection_px()
    k = int(np.argmax(dl))
    # biased low by the static background in its window, but in the right direction
    assert 0.5 * dl[k] < pt.deflection_px[k, 0] <= dl[k] + 0.1


def test_multiple_points_per_pillar_and_given_radius():
    rec = _recording(2.0, n_frames=25)
    sp = rec.params
    (ly, lx), (ry, rx) = sp.pillar_left_yx, sp.pillar_right_yx
    pp = PillarParams(left=[[ly - 3, lx - 3], [ly + 3, lx + 2]], right=[[ry, rx]], radius_px=sp.pillar_radius_px + 2)
    pt = track_pillars(rec.frames, pp, reference=0, fps=sp.fps, pixel_size_um=sp.pixel_size_um)
    dl, dr = rec.truth.inward_deflection_px()
    assert np.abs(pt.deflection_px[:, 0] - dl).max() < 0.03
    assert np.abs(pt.deflection_px[:, 1] - dr).max() < 0.03
    np.testing.assert_allclose(pt.centers_rest_px[0], [ly, lx - 0.5])


def test_stiffness_from_geometry():
    # round pillar loaded at the top: 3 E I / L^3
    E, d, L = 1.6, 100.0, 500.0
    I = np.pi * d ** 4 / 64
    assert pillar_stiffness_from_geometry(E, L, diameter_um=d) == pytest.approx(3 * E * I / L ** 3)
    # loaded at a < L: 6 E I / (a^2 (3L - a)); lower a → stiffer
    a = 400.0
    assert pillar_stiffness_from_geometry(E, L, a, diameter_um=d) == pytest.approx(6 * E * I / (a * a * (3 * L - a)))
    # rectangular
    w, t = 80.0, 40.0
    assert pillar_stiffness_from_geometry(E, L, width_um=w, thickness_um=t) == pytest.approx(3 * E * w * t ** 3 / 12 / L ** 3)
    # d ln k / d ln a ≈ −1.6 near a = 0.8 L (the sensitivity quoted in DESIGN.md)
    k1 = pillar_stiffness_from_geometry(E, L, a, diameter_um=d)
    k2 = pillar_stiffness_from_geometry(E, L, a * 1.01, diameter_um=d)
    assert -2.0 < np.log(k2 / k1) / np.log(1.01) < -1.4
    pp = PillarParams(left=[[0, 0]], right=[[0, 9]], E_MPa=E, height_um=L, diameter_um=d)
    assert pp.stiffness() == pytest.approx((3 * E * I / L ** 3,) * 2)
    for bad in (dict(E_MPa=0, height_um=L, diameter_um=d), dict(E_MPa=E, height_um=L),
                dict(E_MPa=E, height_um=L, force_location_um=600, diameter_um=d)):
        with pytest.raises(InputError):
            pillar_stiffness_from_geometry(**bad)


def test_no_stiffness_gives_deflection_only():
    rec = _recording(1.0, n_frames=15)
    sp = rec.params
    pp = PillarParams(**sp.pillar_points())
    pt = track_pillars(rec.frames, pp, reference=0, fps=sp.fps, pixel_size_um=sp.pixel_size_um)
    with pytest.warns(NoStiffnessWarning):
        f = force_trace(pt, pp)
    assert not f.has_force and f.force_uN is None
    assert f.deflection_left_um.max() > 0


def test_pillar_input_errors():
    frames = np.zeros((3, 50, 60), np.float32)
    with pytest.raises(InputError, match="outside"):
        track_pillars(frames, PillarParams(left=[[10, 10]], right=[[70, 20]]), reference=0, fps=30.0, pixel_size_um=4.0)
    with pytest.raises(InputError, match="left pillar"):
        track_pillars(frames, PillarParams(right=[[10, 20]]), reference=0, fps=30.0, pixel_size_um=4.0)
    with pytest.raises(MetadataError, match="pixel size") as e:
        track_pillars(frames, PillarParams(left=[[10, 10]], right=[[10, 50]]), reference=0, fps=30.0,
                      pixel_size_um=None)
    assert e.value.param == "pixel_size_um"
    with pytest.raises(MetadataError, match="frame rate") as e:
        track_pillars(frames, PillarParams(left=[[10, 10]], right=[[10, 50]]), reference=0, fps=None, pixel_size_um=4.0)
    assert e.value.param == "fps"
    with pytest.raises(InputError, match="method"):
        PillarParams(left=[[1, 1]], right=[[1, 5]], method="magic").validate()
    with pytest.raises(InputError, match="stiffness"):
        PillarParams(left=[[1, 1]], right=[[1, 5]], stiffness_uN_per_um=-1).validate()


def test_points_from_label_mask_and_radius_estimate():
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=1)
    pts, radius = pillar_points_from_mask(sp.pillar_mask())
    np.testing.assert_allclose(pts["left"][0], sp.pillar_left_yx, atol=0.05)
    np.testing.assert_allclose(pts["right"][0], sp.pillar_right_yx, atol=0.05)
    assert radius == pytest.approx(0.85 * sp.pillar_radius_px, abs=1.0)
    frame = generate(sp).frames[0]
    # the strongest edge: the inner or the outer edge of the pillar top's dark ring
    est = estimate_pillar_radius(frame, sp.pillar_left_yx)
    assert sp.pillar_radius_px - sp.pillar_ring_px - 1.5 < est < sp.pillar_radius_px + 1.5
    with pytest.raises(InputError, match="labelled 2"):
        pillar_points_from_mask(np.ones((20, 20), np.uint8))


def test_match_quality_reads_crops_equal_to_the_full_frames(rec):
    """match_quality samples only the crop the discs visit: the same values as sampling whole
    frames, here with a disc pushed past the frame border by a large displacement."""
    from scipy import ndimage as ndi

    from napari_eht_vp.core.geometry import disc_points
    from napari_eht_vp.core.pillars import match_quality

    sp = rec.params
    pts = sp.pillar_points()
    centers = {side: np.asarray(pts[side], float).reshape(-1, 2) for side in ("left", "right")}
    radius = {"left": 6.0, "right": 7.5}
    T = rec.frames.shape[0]
    rng = np.random.default_rng(2)
    disp = rng.normal(0.0, 0.3, (T, 2, 2))
    disp[T // 2, 1] = (0.0, 40.0)  # the right disc leaves the frame in one frame
    got = match_quality(rec.frames, centers, radius, disp, 0)
    want = np.zeros((T, 2))
    for j, side in enumerate(("left", "right")):
        p = np.vstack([disc_points(c, radius[side]) for c in centers[side]])
        r0 = ndi.map_coordinates(rec.frames[0].astype(float), p.T, order=1, mode="nearest")
        r0 = r0 - r0.mean()
        for k in range(T):
            v = ndi.map_coordinates(rec.frames[k].astype(float), (p + disp[k, j]).T, order=1, mode="nearest")
            v = v - v.mean()
            want[k, j] = (r0 * v).sum() / ((np.sqrt((r0 ** 2).sum()) + 1e-12) * (np.sqrt((v ** 2).sum()) + 1e-12))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.median(got) > 0.5 and got[T // 2, 1] < np.median(got[:, 1]) - 0.3  # the lost disc matches worse
