"""Flow on the real microbundle recording (../shared/data): backends agree, reference choice."""

import warnings
from pathlib import Path

import numpy as np
import pytest

from napari_eht_vp.core.flow import FlowParams, RestFrameWarning, choose_reference_frame, iter_flows

DATA = Path(__file__).resolve().parents[3] / ".." / "shared" / "data"
MOVIE = DATA / "microbundle_real_100f.tif"
LABELS = DATA / "microbundle_real_100f_pillars.tif"

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not (MOVIE.exists() and LABELS.exists()),
                       reason=f"real data not found in {DATA} (shared data folder beside the checkout)"),
]


@pytest.fixture(scope="module")
def movie():
    import tifffile
    return tifffile.imread(MOVIE), tifffile.imread(LABELS)


def test_pillar_motion_tvl1_agrees_with_dis(movie):
    data, labels = movie
    ys, xs = np.nonzero(labels == 1)  # left pillar top
    box = (int(ys.min()) - 20, int(ys.max()) + 20, max(0, int(xs.min()) - 20), int(xs.max()) + 20)
    mask = (labels == 1)[box[0]:box[1], box[2]:box[3]]
    frames = data[:30]
    traj = {}
    for method in ("tvl1", "dis"):
        traj[method] = np.zeros((30, 2))
        for t, f in iter_flows(frames, FlowParams(method=method), bbox=box, reference=0):
            traj[method][t] = np.median(f[mask], axis=0)
    tv, dis = traj["tvl1"], traj["dis"]
    print(f"left pillar x-deflection (tvl1): peak {tv[:, 1].max():.3f} px at frame {tv[:, 1].argmax()}, "
          f"rest frames 17–26: {np.abs(tv[17:27]).max():.3f} px; max |tvl1 − dis| {np.abs(tv - dis).max():.3f} px")
    assert 0.7 < tv[:, 1].max() < 1.4             # the README: peak pillar deflections of 1–2 px
    assert np.abs(tv[17:27]).max() < 0.06          # back to rest between beats
    assert np.abs(tv - dis).max() < 0.04           # two independent methods agree


def test_reference_choice_on_real_recording(movie):
    data, _ = movie
    with warnings.catch_warnings():
        warnings.simplefilter("error", RestFrameWarning)
        ref, info = choose_reference_frame(data)
    m = np.asarray(info["motion"])
    assert info["active"] and len(info["intervals"]) >= 4       # ~4 beats → ≥ 4 quiet stretches
    assert m[ref] <= info["threshold"] and info["interval"][0] <= ref < info["interval"][1]
    # starting the recording at the peak of a contraction (frame 6) is flagged
    with pytest.warns(RestFrameWarning):
        choose_reference_frame(data[6:])
