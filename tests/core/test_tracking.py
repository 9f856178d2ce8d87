"""Particle tracking through optical flow (core/tracking.py) against synthetic ground truth.

Recordings are small (160 × 420 px, 40 frames at 100 fps, a short 3 Hz twitch) so that the
TV-L1 runs take seconds. Numbers measured when written are in docs/tracking.md.
"""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.particles import GridParams, make_grid
from napari_eht_vp.core.roi import roi_bbox, roi_mask
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.tracking import FlowCache, retrack, track_particles, track_points
from napari_eht_vp.core.twitch import HillTwitch

TWITCH = dict(time_to_peak_s=0.07, rt50_s=0.05, rt90_s=0.11)


def _recording(peak_px, n_frames=40, noise=0.002, seed=1, rate_hz=3.0, onset_s=0.03):
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=n_frames, fps=100.0, noise_sigma=noise, seed=seed)
    tw = HillTwitch.from_metrics(**TWITCH, rate_hz=rate_hz, onset_s=onset_s)
    return generate(sp, AnalyticContraction(sp, peak_displacement_px=peak_px, twitch=tw))


def _setup(rec, inset=5.0):
    sp = rec.params
    roi = sp.roi_polygon()
    grid = make_grid(roi, sp.axis_yx, GridParams(rows=5, cols=20, inset_px=inset), shape_yx=sp.shape_yx)
    bbox = roi_bbox(roi, sp.shape_yx, margin_px=16)
    return grid, bbox, roi_mask(roi, sp.shape_yx)


def _errors(tracks, rec):
    true = rec.truth.positions_px(tracks.positions_px[tracks.reference_frame])
    return np.hypot(*np.moveaxis(tracks.positions_px - true, -1, 0)), true


@pytest.fixture(scope="module")
def rec8():
    return _recording(8.0)


@pytest.mark.parametrize("method", ["tvl1", "dis"])
def test_reference_mode_accuracy_at_8px(rec8, method):
    grid, bbox, mask = _setup(rec8)
    tr = track_particles(rec8.frames, grid, FlowParams(method=method, reference_frame=0), fps=100.0,
                         pixel_size_um=4.0, axis_yx=rec8.params.axis_yx, bbox=bbox, mask=mask)
    err, true = _errors(tr, rec8)
    peak = np.abs(true - true[0]).max()
    assert 6.0 < peak < 9.0
    rms = float(np.sqrt((err ** 2).mean()))
    assert rms <= 0.05, rms
    np.testing.assert_array_equal(tr.row, grid.row)
    assert tr.reference_frame == 0 and tr.quality.shape == (len(grid),)
    assert np.median(tr.quality) > 0.9


def test_refinement_reduces_edge_bias(rec8):
    grid, bbox, mask = _setup(rec8)
    fp = FlowParams(method="tvl1", reference_frame=0)
    raw = track_points(rec8.frames, grid.positions_px, fp, bbox=bbox, refine=False, quality=False)
    ref = track_points(rec8.frames, grid.positions_px, fp, bbox=bbox, mask=mask, quality=False)
    true = rec8.truth.positions_px(grid.positions_px)
    rms = lambda p: float(np.sqrt(((p - true) ** 2).sum(-1).mean()))  # noqa: E731
    edge = (grid.row == 0) | (grid.row == grid.n_rows - 1)
    e_raw = np.sqrt(((raw.positions_px - true) ** 2).sum(-1)[:, edge].mean())
    e_ref = np.sqrt(((ref.positions_px - true) ** 2).sum(-1)[:, edge].mean())
    assert rms(ref.positions_px) < rms(raw.positions_px)
    assert e_ref < 0.7 * e_raw


def test_large_displacement_15px_and_return_to_rest():
    # one full beat (onset 0.03 s, over by ~0.3 s) in 45 frames; rest at the end
    rec = _recording(15.0, n_frames=45, rate_hz=0.0)
    grid, bbox, mask = _setup(rec, inset=6.0)
    tr = track_particles(rec.frames, grid, FlowParams(method="tvl1", reference_frame=0), fps=100.0,
                         pixel_size_um=4.0, axis_yx=rec.params.axis_yx, bbox=bbox, mask=mask)
    err, true = _errors(tr, rec)
    assert np.abs(true - true[0]).max() > 12.0
    assert float(np.sqrt((err ** 2).mean())) <= 0.06
    # after the beat (the twitch tail leaves < 0.03 px) the particles are back where they started
    back = np.hypot(*(tr.positions_px[-1] - tr.positions_px[0]).T)
    assert np.abs(true[-1] - true[0]).max() < 0.03
    assert float(np.sqrt((back ** 2).mean())) <= 0.05


def test_frame_to_frame_mode(rec8):
    grid, bbox, _ = _setup(rec8, inset=8.0)
    # reference frame 35 (at rest, after the first beat): frames before it use the backward steps
    fp = FlowParams(method="tvl1", mode="frame_to_frame", reference_frame=35)
    tr = track_particles(rec8.frames, grid, fp, fps=100.0, pixel_size_um=4.0, axis_yx=rec8.params.axis_yx,
                         bbox=bbox)
    assert tr.reference_frame == 35
    np.testing.assert_allclose(tr.positions_px[35], grid.positions_px)
    true = rec8.truth.positions_px(grid.positions_px)
    assert np.abs(true[35] - grid.positions_px).max() < 0.05
    err = np.hypot(*np.moveaxis(tr.positions_px - true, -1, 0))
    # errors accumulate from step to step (no refinement in this mode): looser than reference mode
    assert float(np.sqrt((err ** 2).mean())) < 0.3
    assert float(np.sqrt((err[:5] ** 2).mean())) < 0.2  # back at rest before the beat


def test_flow_cache_and_retrack_reproduce_tracks(rec8, tmp_path):
    grid, bbox, mask = _setup(rec8)
    fp = FlowParams(method="dis", reference_frame=0)
    with FlowCache(directory=tmp_path) as cache:
        tr = track_particles(rec8.frames, grid, fp, fps=100.0, pixel_size_um=4.0, axis_yx=(0, 1), bbox=bbox,
                             cache=cache, mask=mask)
        assert cache.complete and cache.path.is_file()
        assert cache.nbytes == rec8.params.n_frames * (bbox[1] - bbox[0]) * (bbox[3] - bbox[2]) * 2 * 4
        # re-tracking the same points gives the same positions, without recomputing the flow
        again = retrack(cache, grid.positions_px[:7])
        np.testing.assert_allclose(again, tr.positions_px[:, :7], atol=1e-9)
        # a moved / added particle is tracked correctly
        new = grid.positions_px[[10, 55]] + np.array([[1.3, -2.1], [0.4, 3.7]])
        pos = retrack(cache, new)
        true = rec8.truth.positions_px(new)
        assert float(np.sqrt(((pos - true) ** 2).sum(-1).mean())) < 0.05
        # a second tracking call with the complete cache does not need the flow backend
        tr2 = track_particles(rec8.frames, grid, fp, fps=100.0, pixel_size_um=4.0, axis_yx=(0, 1), bbox=bbox,
                              cache=cache, mask=mask)
        np.testing.assert_allclose(tr2.positions_px, tr.positions_px)
        path = cache.path
    assert not path.exists()  # closing the cache deletes its file
    with pytest.raises(InputError):
        retrack(FlowCache(), new)


def test_retrack_frame_to_frame_reproduces_tracks(rec8):
    # frame-to-frame mode, reference in the middle: forward advection and the backward
    # fixed-point solve in retrack must give what track_points gave
    grid, bbox, _mask = _setup(rec8)
    fp = FlowParams(method="dis", mode="frame_to_frame", reference_frame=20)
    with FlowCache(in_memory=True) as cache:
        res = track_points(rec8.frames, grid.positions_px[:5], fp, bbox=bbox, cache=cache, quality=False)
        again = retrack(cache, grid.positions_px[:5])
    np.testing.assert_allclose(again, res.positions_px, atol=1e-9)


def test_quality_flags_decorrelated_patch(rec8):
    frames = rec8.frames.astype(np.float32).copy()
    rng = np.random.default_rng(5)
    lo, hi = float(frames.min()), float(frames.max())
    # a region whose texture changes randomly every frame (untrackable)
    frames[:, 70:95, 190:215] = rng.uniform(lo, hi, size=(frames.shape[0], 25, 25))
    grid, bbox, mask = _setup(rec8)
    pts = np.vstack([grid.positions_px, [[82.0, 202.0]]])
    tr = track_particles(frames, pts, FlowParams(method="dis", reference_frame=0), fps=100.0, pixel_size_um=4.0,
                         bbox=bbox, mask=mask)
    assert tr.quality[-1] < 0.5
    far = np.hypot(*(grid.positions_px - [82.0, 202.0]).T) > 30
    assert np.median(tr.quality[:-1][far]) > 0.9


def test_bad_inputs(rec8):
    grid, bbox, _ = _setup(rec8)
    fp = FlowParams(method="dis", reference_frame=0)
    with pytest.raises(MetadataError, match="frame rate") as e:
        track_particles(rec8.frames, grid, fp, fps=None, pixel_size_um=4.0)
    assert e.value.param == "fps"
    with pytest.raises(MetadataError, match="pixel size") as e:
        track_particles(rec8.frames, grid, fp, fps=100.0, pixel_size_um=None)
    assert e.value.param == "pixel_size_um"
    with pytest.raises(InputError, match="outside"):
        track_points(rec8.frames, [[500.0, 10.0]], fp)
    with pytest.raises(InputError, match="Reference frame"):
        track_points(rec8.frames, grid.positions_px, FlowParams(method="dis", reference_frame=99), bbox=bbox)
    with pytest.raises(InputError, match="No points"):
        track_points(rec8.frames, np.zeros((0, 2)), fp)


def test_prefetched_flows_keep_order_and_hand_on_a_cancel():
    """The flow worker thread of the tracking loop: items in order, an exception raised in the
    source (a progress callback cancelling) re-raised in the consumer, and closing stops it."""
    from napari_eht_vp.core.tracking import _prefetched

    class Stop(Exception):
        pass

    def source(n, fail_at=None):
        for t in range(n):
            if t == fail_at:
                raise Stop
            yield t, np.full((3, 4, 2), t, np.float32)

    assert [t for t, _ in _prefetched(source(6))] == list(range(6))
    got = []
    with pytest.raises(Stop):
        for t, f in _prefetched(source(6, fail_at=3)):
            got.append(int(f[0, 0, 0]))
    assert got == [0, 1, 2]
    it = _prefetched(source(10**6))
    next(it)
    it.close()
    it._thread.join(timeout=5)
    assert not it._thread.is_alive()
