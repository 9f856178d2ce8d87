"""Synthetic recordings: rendering exactness against the ground truth, determinism, files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage, optimize

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.synthetic import (
    AnalyticContraction,
    DisplacementSource,
    GroundTruth,
    RigidShift,
    SyntheticParams,
    generate,
    sample_recording,
)
from napari_eht_vp.core.synthetic.render import _inverse_map
from napari_eht_vp.core.twitch import HillTwitch
from napari_eht_vp.core.video import read_video

SMALL = dict(shape_yx=(120, 300), n_frames=4, dtype="float32")


def _phase_shift(ref, img, upsample=2000):
    """Displacement (dy, dx) of ``img`` relative to ``ref`` by upsampled phase correlation.

    Both images are band-passed (difference of Gaussians σ 0.7 / 3 px) and Hann-windowed
    first: without the band-pass, the static window biases the peak of these large-scale
    images (tissue block, pillars) by ~0.05 px towards zero, for any renderer (measured also
    on ``ndimage.shift``-ed images).
    """
    from skimage.registration import phase_cross_correlation

    def prep(a):
        a = np.asarray(a, float)
        a = ndimage.gaussian_filter(a, 0.7) - ndimage.gaussian_filter(a, 3.0)
        return a * np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))

    shift, _, _ = phase_cross_correlation(prep(ref), prep(img), upsample_factor=upsample, normalization=None)
    return -np.asarray(shift)


def _register_patch(ref, img, centre_yx, guess_yx=(0.0, 0.0), half=9):
    """Local sub-pixel registration: the displacement (dy, dx) of the patch of ``ref`` centred
    on the integer pixel ``centre_yx`` in ``img`` (affine warp, least squares, cubic spline)."""
    cy, cx = int(round(centre_yx[0])), int(round(centre_yx[1]))
    qy, qx = np.mgrid[-half: half + 1, -half: half + 1].astype(float)
    target = ref[cy - half: cy + half + 1, cx - half: cx + half + 1].astype(float).ravel()
    coeffs = ndimage.spline_filter(img.astype(float), order=3)

    def resid(p):
        dy, dx, a, b, c, d = p
        y = cy + qy + dy + a * qy + b * qx
        x = cx + qx + dx + c * qy + d * qx
        v = ndimage.map_coordinates(coeffs, [y.ravel(), x.ravel()], order=3, prefilter=False)
        return v - target

    sol = optimize.least_squares(resid, [guess_yx[0], guess_yx[1], 0, 0, 0, 0], xtol=1e-12, ftol=1e-14, gtol=1e-14)
    return sol.x[:2]


def test_protocol_conformance():
    p = SyntheticParams(**SMALL)
    assert isinstance(AnalyticContraction(p), DisplacementSource)
    assert isinstance(RigidShift(), DisplacementSource)


def test_zero_displacement_gives_identical_frames():
    p = SyntheticParams(**SMALL)
    rec = generate(p, AnalyticContraction(p, peak_displacement_px=0.0))
    for t in range(1, rec.n_frames):
        np.testing.assert_array_equal(rec.frames[t], rec.frames[0])
    assert np.ptp(rec.frames[0]) > 0.3  # a real image, not a blank
    np.testing.assert_array_equal(rec.truth.pillar_deflection_px, 0.0)


def test_frame0_at_rest_and_reference_is_rest():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=30, fps=100.0, dtype="float32")
    src = AnalyticContraction(p, peak_displacement_px=3.0)
    rest = generate(p, AnalyticContraction(p, peak_displacement_px=0.0))
    rec = generate(p, src)
    np.testing.assert_array_equal(rec.frames[0], rest.frames[0])
    pts = np.array([[60.0, 150.0], [60.0, 60.0], [70.0, 200.0]])
    np.testing.assert_allclose(rec.truth.positions_px(pts)[0], pts, atol=0)
    assert np.abs(rec.frames[20] - rest.frames[0]).max() > 0.05  # it does move later


def test_global_shift_recovered_by_phase_correlation():
    p = SyntheticParams(shape_yx=(160, 400), n_frames=1, dtype="float32")
    ref = generate(p, RigidShift()).frames[0]
    errs = []
    for shift in [(0.37, -0.61), (-0.123, 0.851), (0.5, 0.25)]:
        img = generate(p, RigidShift(global_shift_yx_px=shift)).frames[0]
        got = _phase_shift(ref, img)
        errs.append(np.abs(got - shift).max())
    print(f"global shift: phase-correlation max error {max(errs):.5f} px")
    assert max(errs) < 0.01


def test_rigid_tissue_and_pillar_shift_recovered_on_tissue_crop():
    p = SyntheticParams(shape_yx=(160, 400), n_frames=1, dtype="float32")
    ref = generate(p, RigidShift()).frames[0]
    shift = (0.29, -0.47)
    img = generate(p, RigidShift(shift_yx_px=shift)).frames[0]
    cy = int(p.centre_yx[0])
    crop = (slice(cy - 22, cy + 22), slice(110, 290))  # tissue only (strip interior)
    assert p.tissue_mask()[crop].all()
    got = _phase_shift(ref[crop], img[crop])
    err = np.abs(got - shift).max()
    print(f"rigid tissue shift: phase-correlation error {err:.5f} px")
    assert err < 0.01
    # pillar top (rigid, same shift): local registration of a patch on the pillar top
    errp = np.abs(_register_patch(ref, img, p.pillar_left_yx, half=12) - shift).max()
    print(f"rigid pillar shift: patch-registration error {errp:.5f} px")
    assert errp < 0.01


@pytest.mark.parametrize("peak", [2.0, 10.0])
def test_local_patches_follow_ground_truth(peak):
    p = SyntheticParams(shape_yx=(160, 400), n_frames=25, fps=100.0, dtype="float32")
    src = AnalyticContraction(p, peak_displacement_px=peak, transverse_ratio=0.4)
    rec = generate(p, src)
    t = 23  # the twitch peak (onset 0.1 s + time to peak 0.13 s)
    mask = ndimage.binary_erosion(p.tissue_mask(), iterations=11)
    cy, cx = p.centre_yx
    # away from the zones where the tissue blends into the rigid pillar motion (non-affine
    # within a patch): points up to 0.62 L from the centre
    pts = np.array([[cy, cx], [cy - 12, cx - 90], [cy + 12, cx + 80], [cy - 8, cx + 95], [cy + 6, cx - 95]])
    pts = np.round(pts)
    assert mask[pts[:, 0].astype(int), pts[:, 1].astype(int)].all()
    truth = rec.truth.displacement_px(pts)[t]
    assert np.abs(truth).max() > 0.3 * peak  # the points really move
    errs = []
    for q, d_true in zip(pts, truth):
        d = _register_patch(rec.frames[0], rec.frames[t], q, guess_yx=np.round(d_true))
        errs.append(np.abs(d - d_true).max())
    # pillar top: rigid
    lpt = np.round(np.asarray(p.pillar_left_yx))
    d_true = rec.truth.displacement_px(lpt[None])[t, 0]
    np.testing.assert_allclose(d_true, rec.truth.pillar_deflection_px[t, 0])
    d = _register_patch(rec.frames[0], rec.frames[t], lpt, guess_yx=np.round(d_true), half=12)
    errs.append(np.abs(d - d_true).max())
    print(f"peak {peak} px: patch registration vs truth, max error {max(errs):.5f} px")
    assert max(errs) < 0.005  # measured: 0.00015 px (2 px peak), 0.0004 px (10 px peak)


def test_peak_displacement_and_twitch_timing():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=1000, fps=1000.0, dtype="float32")
    for peak in (1.5, 5.0, 15.0):
        src = AnalyticContraction(p, peak_displacement_px=peak)
        from napari_eht_vp.core.synthetic import GroundTruth

        gt = GroundTruth(p, src)
        dl, dr = gt.inward_deflection_px()
        assert dl.max() == pytest.approx(peak, rel=1e-4)
        assert dr.max() == pytest.approx(peak, rel=1e-4)
        assert dl[0] == 0.0  # rest at t = 0
        tpk = gt.time_s[np.argmax(dl)]
        assert tpk == pytest.approx(src.twitch.onset_s + 0.130, abs=0.002)
        # 90 % relaxation ≈ 230 ms after the peak
        after = dl[np.argmax(dl):]
        t90 = np.argmax(after <= 0.1 * peak) / p.fps
        assert t90 == pytest.approx(0.230, abs=0.003)
        # tissue between the pillars moves less than the pillars, the centre not at all
        c = p.centre_yx
        d = gt.displacement_px(np.array([c, c + p.axis_yx * 50]))
        assert np.abs(d[:, 0]).max() < 1e-12
        assert 0 < np.abs(d[:, 1]).max() < peak


def test_pillar_disc_moves_rigidly_and_force_sign():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=30, dtype="float32")
    src = AnalyticContraction(p, peak_displacement_px=4.0)
    t = 0.23
    dp = src.pillar_displacement_px(t)
    for k, c in enumerate(p.pillar_centres_yx()):
        ang = np.linspace(0, 2 * np.pi, 16)
        rr = p.pillar_radius_px * np.array([0.0, 0.5, 0.99])[:, None]
        y = c[0] + rr * np.sin(ang)
        x = c[1] + rr * np.cos(ang)
        dy, dx = src.displacement_px(y, x, t)
        np.testing.assert_allclose(dy, dp[k, 0], atol=1e-12)
        np.testing.assert_allclose(dx, dp[k, 1], atol=1e-12)
    # inward: left moves +x, right moves -x
    assert dp[0, 1] > 0 and dp[1, 1] < 0
    rec = generate(p, src)
    k = 2.677
    force = rec.truth.force_uN(k)
    dl, dr = rec.truth.inward_deflection_px()
    np.testing.assert_allclose(force.deflection_left_um, dl * p.pixel_size_um)
    np.testing.assert_allclose(force.force_left_uN, k * dl * p.pixel_size_um)
    assert force.force_uN.max() > 0 and force.force_uN.min() >= 0
    f2 = rec.truth.force_uN(k, 2 * k)
    np.testing.assert_allclose(f2.force_right_uN, 2 * k * dr * p.pixel_size_um)


def test_inverse_map_converges_to_tolerance():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=2)
    src = AnalyticContraction(p, peak_displacement_px=12.0, transverse_ratio=0.5)
    rng = np.random.default_rng(4)
    X = np.column_stack([rng.uniform(0, 120, 500), rng.uniform(0, 300, 500)])
    t = 0.23
    dy, dx = src.displacement_px(X[:, 0], X[:, 1], t)
    Y, Xr, it = _inverse_map(src, X[:, 0] + dy, X[:, 1] + dx, t)
    assert np.abs(Y - X[:, 0]).max() < 1e-5 and np.abs(Xr - X[:, 1]).max() < 1e-5
    assert it < 50


def test_folding_displacement_raises():
    class Folding(RigidShift):
        def displacement_px(self, y_px, x_px, t_s):
            return 0 * np.asarray(y_px) , -1.5 * (np.asarray(x_px) - 150.0)

    p = SyntheticParams(shape_yx=(40, 300), n_frames=1)
    with pytest.raises(InputError, match="did not converge"):
        generate(p, Folding())


def test_global_drift_moves_background():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=11, fps=10.0, dtype="float32")
    src = AnalyticContraction(p, peak_displacement_px=0.0, drift_px_per_s=(0.05, -0.08))
    rec = generate(p, src)
    np.testing.assert_allclose(rec.truth.global_shift_px[10], [0.05, -0.08])
    bg = (slice(2, 28), slice(100, 200))  # background above the tissue
    assert not p.tissue_mask()[bg].any()
    got = _phase_shift(rec.frames[0][bg], rec.frames[10][bg])
    np.testing.assert_allclose(got, [0.05, -0.08], atol=0.01)
    np.testing.assert_allclose(rec.truth.pillar_deflection_px, 0.0)


def test_determinism_and_seed():
    p = SyntheticParams(shape_yx=(80, 200), n_frames=6, noise_sigma=0.01, flicker_sigma=0.01, seed=7)
    a = generate(p).frames
    b = generate(p).frames
    np.testing.assert_array_equal(a, b)
    c = generate(p.replace(seed=8)).frames
    assert np.abs(a.astype(float) - c).mean() > 100


def test_noise_level():
    p = SyntheticParams(shape_yx=(80, 200), n_frames=2, dtype="float32")
    clean = generate(p).frames
    noisy = generate(p.replace(noise_sigma=0.02)).frames
    assert np.std(noisy - clean) == pytest.approx(0.02, rel=0.05)
    # shot noise: variance = I / N (intensity I as a fraction of full scale)
    shot = generate(p.replace(photons_full_scale=2000.0)).frames
    r = (shot - clean) / np.sqrt(clean / 2000.0)
    assert np.std(r) == pytest.approx(1.0, rel=0.05)


def test_layer_of_and_static_background():
    p = SyntheticParams(shape_yx=(120, 300), n_frames=30, dtype="float32")
    gt = GroundTruth(p, AnalyticContraction(p, peak_displacement_px=3.0, drift_px_per_s=(1.0, 0.0)))
    pts = np.array([[5.0, 150.0], list(p.centre_yx), list(p.pillar_left_yx), list(p.pillar_right_yx)])
    np.testing.assert_array_equal(gt.layer_of(pts), [0, 1, 2, 3])
    moving = gt.positions_px(pts)
    static = gt.positions_px(pts, background_static=True)
    np.testing.assert_allclose(static[:, 0], pts[0] + gt.global_shift_px)  # background: drift only
    np.testing.assert_allclose(static[:, 1:], moving[:, 1:])
    assert np.abs(moving[23, 0] - static[23, 0]).max() > 0.01  # the analytic field is not zero there


def test_appearance_resembles_brightfield_eht():
    p = SyntheticParams()
    img = generate(p.replace(n_frames=1, dtype="float32")).frames[0]
    tissue = p.tissue_mask()
    bg = p.tissue_signed_distance_px(*np.mgrid[0:200, 0:500]) < -8
    pillar = p.pillar_mask() > 0
    core = ndimage.binary_erosion(pillar, iterations=int(p.pillar_ring_px) + 3)
    assert img[bg].mean() > img[tissue].mean() + 0.2  # lighter background
    assert img[core].mean() > img[tissue].mean() + 0.2  # bright pillar tops
    assert img[tissue].std() > 0.04  # textured tissue
    # the dark rim: just inside the outline darker than the tissue interior
    d = p.tissue_signed_distance_px(*np.mgrid[0:200, 0:500])
    rim = tissue & (d > 2) & (d < 6)
    assert img[rim].mean() < img[tissue & (d > 12)].mean()


def test_geometry_helpers():
    p = SyntheticParams()
    poly = p.roi_polygon()
    assert poly.shape[1] == 2 and len(poly) >= 8
    from matplotlib.path import Path as MPath

    inside = MPath(poly[:, ::-1]).contains_points(np.argwhere(p.tissue_mask())[:, ::-1])
    assert inside.mean() > 0.6  # most tissue between the pillars is inside the ROI
    yy, xx = np.mgrid[0:200, 0:500]
    roi_px = MPath(poly[:, ::-1]).contains_points(np.column_stack([xx.ravel(), yy.ravel()])).reshape(200, 500)
    assert (p.tissue_mask()[roi_px]).mean() > 0.97  # and the ROI holds tissue only
    pts = p.pillar_points()
    assert pts["left"][0] == list(p.pillar_left_yx) and pts["right"][0] == list(p.pillar_right_yx)
    np.testing.assert_allclose(p.axis_yx, [0.0, 1.0])
    q = SyntheticParams.from_dict(json.loads(json.dumps(p.to_dict())))
    assert q == p
    with pytest.raises(InputError):
        SyntheticParams(dtype="int7")
    with pytest.raises(InputError):
        SyntheticParams(max_frequency_cyc_per_px=0.6)


def test_tilted_tissue_axis():
    p = SyntheticParams(shape_yx=(200, 400), pillar_left_yx=(80, 60), pillar_right_yx=(130, 340), n_frames=25,
                        dtype="float32")
    src = AnalyticContraction(p, peak_displacement_px=3.0)
    gt = generate(p.replace(n_frames=1), src).truth  # geometry check is enough here
    d = src.pillar_displacement_px(0.23)
    # pillars move along the tilted axis, inward
    np.testing.assert_allclose(d[0] / np.linalg.norm(d[0]), p.axis_yx, atol=1e-9)
    assert np.linalg.norm(d[0]) == pytest.approx(3.0, rel=1e-3)
    assert gt.params.axis_yx[0] > 0


def test_save_roundtrip(tmp_path):
    p = SyntheticParams(shape_yx=(80, 200), n_frames=12, fps=50.0, pixel_size_um=2.5)
    rec = generate(p, AnalyticContraction(p, peak_displacement_px=3.0))
    out = rec.save(tmp_path / "run")
    v = read_video(out / "video.tif")
    assert v.fps == pytest.approx(50.0) and v.pixel_size_um == pytest.approx(2.5)
    np.testing.assert_array_equal(np.asarray(v.data), rec.frames)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["params"]["fps"] == 50.0 and truth["source"]["name"] == "AnalyticContraction"
    assert SyntheticParams.from_dict(truth["params"]) == p
    np.testing.assert_allclose(truth["deflection_left_px"], rec.truth.inward_deflection_px()[0])
    roi = np.asarray(json.loads((out / "roi.json").read_text()))
    assert roi.ndim == 2 and roi.shape[1] == 2
    pil = json.loads((out / "pillars.json").read_text())
    assert set(pil) == {"left", "right"} and np.shape(pil["left"]) == (1, 2)
    csv = np.genfromtxt(out / "truth_pillars.csv", delimiter=",", names=True)
    assert len(csv) == 12
    np.testing.assert_allclose(csv["deflection_left_um"], rec.truth.force_uN(1.0).deflection_left_um, atol=1e-6)
    v2 = rec.video
    assert v2.fps == 50.0 and v2.pixel_size_um == 2.5 and v2.shape == (12, 80, 200)


def test_sample_recording():
    rec = sample_recording()
    assert rec.frames.shape == (60, 200, 500) and rec.frames.dtype == np.uint16
    assert rec.fps == 100.0
    dl, _ = rec.truth.inward_deflection_px()
    assert dl[0] == 0 and dl.max() == pytest.approx(2.0, rel=1e-3)


def test_custom_twitch_rate():
    p = SyntheticParams(shape_yx=(80, 200), n_frames=300, fps=100.0)
    src = AnalyticContraction(p, peak_displacement_px=1.0, twitch=HillTwitch(rate_hz=2.0))
    from napari_eht_vp.core.synthetic import GroundTruth

    dl, _ = GroundTruth(p, src).inward_deflection_px()
    peaks = np.flatnonzero((dl[1:-1] > dl[:-2]) & (dl[1:-1] >= dl[2:]) & (dl[1:-1] > 0.5)) + 1
    assert len(peaks) == 6  # 3 s at 2 Hz
    np.testing.assert_allclose(np.diff(peaks), 50, atol=1)


def test_cli_synth(tmp_path):
    import argparse

    from napari_eht_vp.cli import synth

    parser = argparse.ArgumentParser()
    synth.register(parser.add_subparsers(dest="command"))
    pfile = tmp_path / "p.json"
    pfile.write_text(json.dumps({"synthetic": {"tissue_level": 0.45}, "source": {"transverse_ratio": 0.2}}))
    args = parser.parse_args(["synth", "--out", str(tmp_path / "o"), "--frames", "8", "--fps", "40",
                              "--pixel-size", "3.5", "--peak-displacement-px", "6", "--noise", "0.003",
                              "--seed", "5", "--shape", "100", "260", "--params", str(pfile),
                              "--drift", "0.5", "-0.25", "--psf-sigma", "0.7", "--flicker", "0.01"])
    assert args.func(args) == 0
    v = read_video(tmp_path / "o" / "video.tif")
    assert v.shape == (8, 100, 260) and v.fps == pytest.approx(40.0) and v.pixel_size_um == pytest.approx(3.5)
    truth = json.loads((tmp_path / "o" / "truth.json").read_text())
    assert truth["params"]["tissue_level"] == 0.45 and truth["params"]["seed"] == 5
    assert truth["source"]["peak_displacement_px"] == 6.0 and truth["source"]["transverse_ratio"] == 0.2
    assert truth["params"]["pillar_left_yx"][0] == 50.0  # geometry re-derived for the new shape
    assert truth["params"]["psf_sigma_px"] == 0.7 and truth["params"]["flicker_sigma"] == 0.01
    assert truth["source"]["drift_px_per_s"] == [0.5, -0.25]
    np.testing.assert_allclose(truth["global_shift_px"][-1], [0.5 * 7 / 40, -0.25 * 7 / 40])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"synthetic": {}, "source": {"nonsense": 1}}))
    args = parser.parse_args(["synth", "--out", str(tmp_path / "o2"), "--params", str(bad)])
    with pytest.raises(InputError, match="nonsense"):
        args.func(args)


def test_trace_twitch_and_fast_pacing_reach_requested_peak():
    from napari_eht_vp.core.synthetic import GroundTruth
    from napari_eht_vp.core.twitch import TraceTwitch

    p = SyntheticParams(shape_yx=(80, 200), n_frames=2000, fps=1000.0)
    tr = TraceTwitch(time_s=[0.0, 0.2, 0.3, 0.6, 2.0], tension_kPa_values=[0.0, 0.0, 3.0, 0.0, 0.0])
    dl, dr = GroundTruth(p, AnalyticContraction(p, peak_displacement_px=4.0, twitch=tr)).inward_deflection_px()
    assert dl.max() == pytest.approx(4.0, rel=1e-6) and dl[:200].max() == 0.0
    assert np.argmax(dl) == 300
    # 3 Hz pacing: the twitches overlap, the highest peak still equals the requested value
    src = AnalyticContraction(p, peak_displacement_px=2.0, twitch=HillTwitch(rate_hz=3.0))
    dl, _ = GroundTruth(p, src).inward_deflection_px()
    assert dl.max() == pytest.approx(2.0, rel=1e-4)


def test_numba_kernels_match_numpy_references():
    from napari_eht_vp.core.synthetic import render as R
    from napari_eht_vp.core.synthetic import sources as S

    v = np.linspace(-0.5, 1.5, 4001)
    np.testing.assert_allclose(R._soft_range_kernel(v, 0.02, 0.98, 0.02), R._soft_range(v), atol=1e-12)
    mid = (v > 0.45) & (v < 0.55)
    np.testing.assert_allclose(R._soft_range(v)[mid], v[mid], atol=1e-9)  # unchanged mid-range
    p = SyntheticParams(pillar_left_yx=(90, 70), pillar_right_yx=(120, 430))  # tilted axis
    src = AnalyticContraction(p, peak_displacement_px=3.0, transverse_ratio=0.4)
    rng = np.random.default_rng(0)
    y, x = rng.uniform(0, 200, 4000), rng.uniform(0, 500, 4000)
    t = 0.23
    uy, ux = src.displacement_px(y, x, t)
    vy, vx = src._u_lin(y, x, float(src.strain(t)))
    d = src.pillar_displacement_px(t)
    for k, (cy, cx) in enumerate(p.pillar_centres_yx()):
        chi = 1.0 - S._smootherstep01((np.hypot(y - cy, x - cx) - p.pillar_radius_px) / src.anchor_width_px)
        vy, vx = vy + chi * (d[k, 0] - vy), vx + chi * (d[k, 1] - vx)
    np.testing.assert_allclose(uy, vy, atol=1e-12)
    np.testing.assert_allclose(ux, vx, atol=1e-12)


def test_inverse_map_only_needs_to_converge_where_tissue_can_show():
    class WildBackground(RigidShift):
        """Rigid 0.4 px shift on the tissue, a folding (non-invertible) field far from it."""

        def __init__(self, params):
            super().__init__(shift_yx_px=(0.0, 0.4))
            self.p = params

        def displacement_px(self, y_px, x_px, t_s):
            y, x = np.broadcast_arrays(np.asarray(y_px, float), np.asarray(x_px, float))
            far = self.p.tissue_signed_distance_px(y, x) < -30
            dx = np.where(far, -1.5 * (x - 150.0), 0.4)
            return np.zeros_like(y), dx

    p = SyntheticParams(shape_yx=(120, 300), n_frames=1, dtype="float32")
    ref = generate(p, RigidShift()).frames[0]
    img = generate(p, WildBackground(p)).frames[0]
    cy, cx = map(int, p.centre_yx)
    d = _register_patch(ref, img, (cy, cx), half=9)
    np.testing.assert_allclose(d, [0.0, 0.4], atol=0.002)


def test_frames_are_band_limited():
    """Almost no power near Nyquist (no aliasing): < 1e-6 of the (windowed) frame's power
    lies above 0.4 cycles/px; sharp 0.5 px edges would put > 1e-4 there."""
    def high_fraction(img, cut=0.4):
        w = np.outer(np.hanning(img.shape[0]), np.hanning(img.shape[1]))
        F = np.abs(np.fft.fft2((img - img.mean()) * w)) ** 2
        fr = np.maximum(np.abs(np.fft.fftfreq(img.shape[0]))[:, None], np.abs(np.fft.fftfreq(img.shape[1]))[None, :])
        return F[fr > cut].sum() / F.sum()

    p = SyntheticParams(n_frames=1, dtype="float32")
    smooth = high_fraction(generate(p).frames[0].astype(float))
    from napari_eht_vp.core.synthetic import AliasingWarning

    with pytest.warns(AliasingWarning) as rec:
        sharp_p = p.replace(edge_softness_px=0.5)
    assert {w.message.param for w in rec if w.category is AliasingWarning} == {"synthetic.edge_softness_px"}
    sharp = high_fraction(generate(sharp_p).frames[0].astype(float))
    print(f"power above 0.4 cycles/px: {smooth:.2e} (sharp edges: {sharp:.2e})")
    assert smooth < 1e-6 < 1e-4 < sharp
