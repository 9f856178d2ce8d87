"""Reliability matrix, part 5: pillar force without bias (docs/reliability.md §5): the rest state
is the most relaxed state (sub-frame), the pillar disc comes from the top's edge whatever point
was clicked, and both tops can be found automatically."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.particles import GridParams
from napari_eht_vp.core.pillar_tops import detect_pillar_tops, fit_pillar_top
from napari_eht_vp.core.pillars import PillarParams, resolve_discs
from napari_eht_vp.core.pipeline import run_track
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch

K = 2.677


@pytest.fixture(scope="module")
def unrelaxed():
    """1.25 Hz twitch with a slow decay (0.42 s half-decay): it never fully relaxes between beats;
    the first 0.2 s are at true rest. 30 fps, 4 px peak pillar displacement."""
    sp = SyntheticParams(shape_yx=(120, 320), n_frames=75, fps=30.0, noise_sigma=0.003, seed=3)
    tw = HillTwitch(rate_hz=1.25, onset_s=0.2, decay_s=0.42)
    return generate(sp, AnalyticContraction(sp, peak_displacement_px=4.0, twitch=tw))


def _run(rec, **flow):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run_track(rec.video, roi=rec.params.roi_polygon(),
                         pillars=PillarParams(**rec.params.pillar_points(), stiffness_uN_per_um=K),
                         grid=GridParams(rows=2, cols=4), flow=FlowParams(method="dis", **flow),
                         measure_background=False)


def test_rest_is_the_most_relaxed_state(unrelaxed):
    res = _run(unrelaxed)
    truth = unrelaxed.truth.force_uN(K).force_uN
    err = res.force.force_uN.max() / truth.max() - 1
    assert abs(err) < 0.01                       # before: −4.6 % (rest frame in mid-diastole)
    dl, dr = unrelaxed.truth.inward_deflection_px()
    offset = res.pillars.deflection_px - np.column_stack([dl, dr])
    assert np.abs(offset.mean(axis=0)).max() < 0.02   # before: 0.18–0.19 px
    rest = res.summary["pillar_tracking"]["rest"]
    assert rest["method"].startswith("most relaxed")
    assert all(dl[f] < 0.02 for f in rest["relaxed_frames"])  # truly relaxed frames
    # the flow uses the same rest frame: the VP displacement is zero there
    assert res.tracks.reference_frame == rest["reference_frame"]
    # the lowest force between beats is reported under its own name and matches the truth's
    between = [truth[int(a):int(b)].min() for a, b in zip(res.beats["force"].peaks[:-1], res.beats["force"].peaks[1:])]
    assert rest["lowest_force_between_beats_uN"] == pytest.approx(np.median(between), abs=0.02 * truth.max())
    assert "diastolic_force_uN" not in rest  # beats.csv's per-beat diastolic_force_at_onset_uN is another quantity


def test_pinned_rest_frame_is_the_zero(unrelaxed):
    pin = 50  # mid-diastole, not relaxed
    res = _run(unrelaxed, reference_frame=pin)
    assert res.summary["pillar_tracking"]["rest"]["method"].startswith("pinned")
    assert res.tracks.reference_frame == pin
    assert abs(res.force.force_uN[pin]) < 1e-9


@pytest.fixture(scope="module")
def frame():
    sp = SyntheticParams(shape_yx=(200, 500), n_frames=2, noise_sigma=0.003, seed=2)
    rec = generate(sp, AnalyticContraction(sp, peak_displacement_px=0.0))
    return sp, np.asarray(rec.frames[0], float)


@pytest.mark.parametrize("off", [(0.0, 0.0), (0.5, 0.0), (-0.3, 0.4), (0.0, -0.6)])
def test_disc_from_an_off_centre_click(frame, off):
    sp, img = frame
    R = sp.pillar_radius_px
    for side in ("left", "right"):
        c = np.array(sp.pillar_points()[side][0])
        top = fit_pillar_top(img, c + R * np.array(off))
        assert np.hypot(*(top.center_yx - c)) < 0.2          # before: the click was the centre
        assert R - sp.pillar_ring_px - 1 < top.edge_radius_px < R   # the top's edge (inside the dark ring)


def test_clicks_on_one_top_give_one_disc(frame):
    sp, img = frame
    R = sp.pillar_radius_px
    c = np.array(sp.pillar_points()["left"][0])
    pp = PillarParams(left=[(c + [0.4 * R, 0]).tolist(), (c - [0, 0.5 * R]).tolist()],
                      right=sp.pillar_points()["right"])
    discs = resolve_discs(img, pp)
    assert discs["left"].centers_yx.shape == (1, 2) and discs["left"].source == "fit"
    assert np.hypot(*(discs["left"].centers_yx[0] - c)) < 0.2
    # before: a 13 px disc on a 34 px pillar from an off-centre click; now 0.75 × the edge radius
    assert discs["left"].radius_px == pytest.approx(0.75 * discs["left"].edge_radius_px)
    assert discs["left"].radius_px > 0.6 * R


def test_a_point_off_any_pillar_is_refused_or_falls_back(frame):
    from napari_eht_vp.core.errors import InputError

    sp, img = frame
    with pytest.raises(InputError):
        fit_pillar_top(np.random.default_rng(0).normal(0, 1, img.shape), (100, 250))


def test_auto_pillars_on_synthetic(frame):
    sp, img = frame
    left, right = detect_pillar_tops(img, roi=sp.roi_polygon())
    assert np.hypot(*(left.center_yx - sp.pillar_points()["left"][0])) < 0.3
    assert np.hypot(*(right.center_yx - sp.pillar_points()["right"][0])) < 0.3


def _banded_tops(band_f, width_px, span_deg, inside=True, seed=0):
    """Two textured bright tops (radius 30 px, known sub-pixel centres) in a dark ring (10 px)
    on a mid-grey background, rendered 2x oversampled, blurred and noisy. The right top has a
    band of tissue over its rim (``inside``: the sector [R - width, R] of the top) or beside it
    (the sector [R, R + width] of the ring), centred on the top of the circle, of level
    ring + band_f (top - ring)."""
    top, ring, bg, R = 0.85, 0.2, 0.5, 30.0
    centres = np.array([(100.3, 110.6), (99.6, 389.2)])
    rng = np.random.default_rng(seed)
    ss, (Y, X) = 2, (200, 500)
    yy, xx = (np.mgrid[:Y * ss, :X * ss] + 0.5) / ss - 0.5
    from scipy import ndimage as ndi

    tex = ndi.gaussian_filter(rng.normal(0, 1, (Y * ss, X * ss)), 3 * ss)
    tex /= tex.std()
    img = bg + 0.05 * tex
    for k, (cy, cx) in enumerate(centres):
        r = np.hypot(yy - cy, xx - cx)
        img = np.where((r >= R) & (r < R + 10), ring + 0.02 * tex, img)
        img = np.where(r < R, top + 0.06 * tex, img)
        if k == 1:
            ang = (np.degrees(np.arctan2(yy - cy, xx - cx)) + 90 + 180) % 360 - 180  # 0 = up
            rad = (r >= R - width_px) & (r < R) if inside else (r >= R) & (r < R + width_px)
            img = np.where(rad & (np.abs(ang) <= span_deg / 2), ring + band_f * (top - ring) + 0.03 * tex, img)
    img = ndi.gaussian_filter(img.reshape(Y, ss, X, ss).mean((1, 3)), 1.0) + rng.normal(0, 0.01, (Y, X))
    return img, centres


@pytest.mark.parametrize("band_f, width_px, span_deg, inside", [
    (0.3, 10, 150, True), (0.45, 6, 90, True), (0.6, 6, 150, True), (0.75, 10, 150, True),
    (0.6, 10, 120, False),
])
def test_tops_with_tissue_over_or_beside_the_rim(band_f, width_px, span_deg, inside):
    """A band over part of the rim (or beside it) must not pull the circle: the outline is
    chosen by consensus with the rest of the circle. Before (strongest step, least-squares start,
    global half level): 5.4, 1.3, 0.9, 0.43 and 6.9 px off."""
    img, centres = _banded_tops(band_f, width_px, span_deg, inside)
    top = fit_pillar_top(img, centres[1] + [5.0, -4.0])
    assert np.hypot(*(top.center_yx - centres[1])) < 0.3
    assert abs(top.edge_radius_px - 30.0) < 0.6
    left, right = detect_pillar_tops(img)
    assert np.hypot(*(left.center_yx - centres[0])) < 0.3 and np.hypot(*(right.center_yx - centres[1])) < 0.3


@pytest.mark.realdata
@pytest.mark.slow
def test_auto_pillars_on_the_real_movie(shared_data):
    import tifffile
    from scipy import ndimage as ndi

    from napari_eht_vp.core.flow import choose_reference_frame
    from napari_eht_vp.core.pillars import pillar_points_from_mask, track_pillars

    v = tifffile.imread(shared_data / "microbundle_real_100f.tif")
    m = tifffile.imread(shared_data / "microbundle_real_100f_pillars.tif")
    ref, _ = choose_reference_frame(v, warn=False)
    left, right = detect_pillar_tops(v[ref])
    errs = [float(np.hypot(*(t.center_yx - np.array(ndi.center_of_mass(m == lab)))))
            for t, lab in ((left, 1), (right, 2))]
    # measured: 1.0 px (left), 3.85 px (right: the mask leaves out a grey band on the top's upper
    # rim that moves with the top; the circle of the unoccluded 3/4 of the outline has the same
    # centre within 0.3 px); docs/reliability.md
    assert errs[0] < 2.0 and errs[1] < 4.5
    pts, r = pillar_points_from_mask(m)

    def peak(pp):
        f = track_pillars(v, pp, reference=ref, fps=30.0, pixel_size_um=4.0).force(K).force_uN
        return f.max() - np.percentile(f, 5)

    f_mask = peak(PillarParams(**pts, radius_px=r))
    f_auto = peak(PillarParams(left=[left.center_yx.tolist()], right=[right.center_yx.tolist()]))
    assert abs(f_auto / f_mask - 1) < 0.02
