"""iter_flows (reference / frame-to-frame, bbox, laziness, progress) and choose_reference_frame."""

import warnings

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import (FlowParams, RestFrameWarning, choose_reference_frame, compute_flow,
                                     iter_flows, sample_flow)

SHAPE = (64, 192)


class LazyFrames:
    """A (T, Y, X) array-like that only hands out single frames and counts the reads."""

    def __init__(self, frames):
        self._frames = frames
        self.shape = frames.shape
        self.dtype = frames.dtype
        self.reads = []

    def __len__(self):
        return self.shape[0]

    def __getitem__(self, t):
        if not isinstance(t, (int, np.integer)):
            raise TypeError("LazyFrames only supports integer frame indexing")
        self.reads.append(int(t))
        return self._frames[t]

    def __array__(self, *a, **k):
        raise AssertionError("the whole stack was materialised")


@pytest.fixture(scope="module")
def beating(synth, texture):
    amp = synth.beat_amplitude(22, [3, 12], 7, 4.0)  # peak axial strain ≈ 10 %
    return amp, synth.render_sequence(texture, SHAPE, amp)


def test_reference_mode_order_accuracy_and_return_to_rest(synth, beating):
    amp, frames = beating
    lazy = LazyFrames(frames)
    ref = 10
    info = {}
    got = list(iter_flows(lazy, FlowParams(), reference=ref, info=info))
    order = [t for t, _ in got]
    assert order == list(range(ref, 22)) + list(range(ref - 1, -1, -1))
    assert max(lazy.reads.count(t) for t in range(22)) <= 1 + (lazy.reads.count(ref) > 0)
    flows = dict(got)
    assert np.all(flows[ref] == 0)
    worst = 0.0
    for t, f in flows.items():
        T = synth.true_flow(synth.contraction_motion(SHAPE, amp[t]), SHAPE)
        worst = max(worst, synth.epe_stats(f, T)[0])
    final = synth.epe_stats(flows[21], np.zeros(SHAPE + (2,), np.float32))[0]
    print(f"reference mode: worst per-frame RMS EPE {worst:.4f} px; final rest frame |flow| RMS {final:.2e} px; "
          f"iterations {info['iterations']}")
    assert worst < 0.03
    assert final < 0.005   # back to rest: ~0 flow
    assert info["reference_frame"] == ref and set(info["iterations"]) == set(range(22)) - {ref}


def test_warm_stream_matches_independent_cold_solves(beating):
    amp, frames = beating
    p = FlowParams()
    stream = dict(iter_flows(frames, p, reference=0))
    for t in (5, 6, 14):
        cold = compute_flow(frames[0], frames[t], p, value_range=(frames[0].min(), frames[0].max()))
        d = np.sqrt((np.sum((stream[t] - cold) ** 2, -1)[8:-8, 8:-8]).mean())
        assert d < 0.01, (t, d)


def test_frame_to_frame_mode_is_consistent(synth, beating):
    amp, frames = beating
    got = list(iter_flows(frames, FlowParams(mode="frame_to_frame")))
    assert [t for t, _ in got] == list(range(1, 22))
    # advect points through the frame-to-frame flows and compare with the true positions
    pts0 = np.array([[y, x] for y in (20.0, 32.0, 44.0) for x in (40.0, 96.0, 150.0)])
    pts = pts0.copy()
    err = 0.0
    for t, f in got:
        pts = pts + sample_flow(f, pts)
        dy, dx = synth.contraction_motion(SHAPE, amp[t])(pts0[:, 0], pts0[:, 1])
        err = max(err, np.abs(pts - (pts0 + np.column_stack([dy, dx]))).max())
    print(f"frame-to-frame: max accumulated point error over 21 frames {err:.4f} px")
    assert err < 0.1


def test_bbox_crop_and_dis_backend(beating):
    amp, frames = beating
    box = (8, 56, 20, 180)
    p = FlowParams(method="dis")
    got = dict(iter_flows(frames, p, bbox=box, reference=0))
    assert got[6].shape == (48, 160, 2)
    crop = frames[:, 8:56, 20:180]
    direct = dict(iter_flows(crop, p, reference=0))
    np.testing.assert_array_equal(got[6], direct[6])


def test_progress_and_cancel(beating):
    _, frames = beating
    calls = []
    list(iter_flows(frames[:5], FlowParams(method="farneback"), reference=0,
                    progress=lambda d, n: calls.append((d, n))))
    assert calls == [(i, 5) for i in range(1, 6)]

    class Stop(Exception):
        pass

    def cancel(done, total):
        if done == 3:
            raise Stop

    seen = []
    with pytest.raises(Stop):
        for t, _ in iter_flows(frames, FlowParams(method="farneback"), reference=0, progress=cancel):
            seen.append(t)
    assert seen == [0, 1]


def test_stream_validation(beating):
    _, frames = beating
    with pytest.raises(InputError, match="Reference frame"):
        next(iter(iter_flows(frames, FlowParams(), reference=99)))
    with pytest.raises(InputError, match="bbox"):
        iter_flows(frames, FlowParams(), bbox=(0, 200, 0, 10), reference=0)
    with pytest.raises(InputError, match="shape"):
        iter_flows(frames[0], FlowParams(), reference=0)
    with pytest.raises(InputError, match="at least 2"):
        iter_flows(frames[:1], FlowParams(mode="frame_to_frame"))


# ---------------------------------------------------------------- reference frame choice

def _beats_sequence(synth, texture, n, starts, length, peak, noise=0.5, seed=2):
    amp = synth.beat_amplitude(n, starts, length, peak)
    return amp, synth.render_sequence(texture, (48, 128), amp, noise=noise, seed=seed)


def test_choose_reference_picks_rest_frame(synth, texture):
    # beats start at 2, 16, 30 (8 frames each): diastole = 10–15, 24–29, 38–41
    amp, frames = _beats_sequence(synth, texture, 42, [2, 16, 30], 8, 3.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RestFrameWarning)
        ref, info = choose_reference_frame(frames)
    print(f"chosen reference {ref}, interval {info['interval']}, intervals {info['intervals']}")
    assert amp[ref] == 0 and amp[ref - 1] == 0 and amp[ref + 1] == 0
    assert info["starts_at_rest"] and info["active"]
    assert len(info["motion"]) == 42
    # a bbox restricted to the moving region works the same
    ref2, _ = choose_reference_frame(frames, bbox=(8, 40, 16, 112))
    assert amp[ref2] == 0


def test_choose_reference_warns_mid_contraction(synth, texture):
    # the recording starts in the middle of a twitch (peak at frame 0)
    amp, frames = _beats_sequence(synth, texture, 34, [-4, 14], 8, 3.0)
    assert amp[0] > 2.5
    with pytest.warns(RestFrameWarning, match="does not start at rest") as rec:
        ref, info = choose_reference_frame(frames)
    assert amp[ref] == 0 and not info["starts_at_rest"]
    assert {w.message.param for w in rec if w.category is RestFrameWarning} == {"reference_frame"}  # --reference-frame
    # iter_flows chooses the reference automatically (and warns too)
    with pytest.warns(RestFrameWarning):
        it_info = {}
        first = next(iter(iter_flows(frames, FlowParams(method="dis"), info=it_info)))
    assert first[0] == ref == it_info["reference_frame"]


def test_choose_reference_without_beats(synth, texture):
    rng = np.random.default_rng(0)
    frames = np.stack([synth.render(texture, (48, 128)) + rng.normal(0, 0.5, (48, 128)) for _ in range(12)])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RestFrameWarning)
        ref, info = choose_reference_frame(frames)
    assert 0 <= ref < 12 and not info["active"]


def test_warm_start_falls_back_on_large_jumps(synth, texture):
    # a twitch of 4 frames: ~6 px change between neighbouring frames, beyond what the finest
    # warm-start levels can recover; the residual check redoes those frames (full pyramid /
    # cold) and every frame stays accurate
    shape = (96, 448)
    amp = synth.beat_amplitude(8, [2], 4, 12.0)
    frames = synth.render_sequence(texture, shape, amp)
    info = {}
    flows = dict(iter_flows(frames, FlowParams(), reference=0, info=info))
    errs = [synth.epe_stats(flows[t], synth.true_flow(synth.contraction_motion(shape, amp[t]), shape))[0]
            for t in range(8)]
    print(f"large jumps: restarts at {info.get('restarts')}, RMS EPE per frame {np.round(errs, 4).tolist()}")
    assert info.get("restarts")
    assert max(errs) < 0.03


def test_video_and_dask_inputs(beating):
    _, frames = beating
    video_mod = pytest.importorskip("napari_eht_vp.core.video")
    da = pytest.importorskip("dask.array")
    p = FlowParams(method="dis")
    ref = dict(iter_flows(frames[:4], p, reference=0))
    vid = dict(iter_flows(video_mod.Video.from_array(frames[:4], fps=30.0), p, reference=0))
    lazy = dict(iter_flows(da.from_array(frames[:4], chunks=(1, 32, 64)), p, reference=0, bbox=(0, 64, 0, 192)))
    for t in range(4):
        np.testing.assert_array_equal(vid[t], ref[t])
        np.testing.assert_array_equal(lazy[t], ref[t])
