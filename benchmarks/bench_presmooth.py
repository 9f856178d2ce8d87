"""TV-L1 presmoothing (``TVL1Params.presmooth_sigma``) on an EHT-like contraction (plain script, not a test).

    python benchmarks/bench_presmooth.py

128 × 448 px band-limited texture, the contraction of tests/core/flow/conftest.py ramped to a
10 px and a 15 px peak in 8 frames, streamed through :func:`iter_flows` (reference mode, warm
start) with σ = 0 (the default) and σ = 0.8 px (IPOL), at noise 0.3 and 2 grey levels; prints
the RMS endpoint error of the last frame against the analytic flow (interior, 12 px margin).
The figures are in docs/optical_flow.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "core" / "flow"))

from conftest import Texture, contraction_motion, render_sequence, true_flow  # noqa: E402

from napari_eht_vp.core.flow import FlowParams, TVL1Params, iter_flows  # noqa: E402


def main():
    shape = (128, 448)
    for peak in (10.0, 15.0):
        amp = np.linspace(0.0, peak, 8)
        for noise in (0.3, 2.0):
            frames = render_sequence(Texture(seed=3), shape, amp, noise=noise)
            rms = []
            for sigma in (0.0, 0.8):
                params = FlowParams(tvl1=TVL1Params(presmooth_sigma=sigma))
                t, f = list(iter_flows(frames, params, reference=0, warm_start=True))[-1]
                e = (f - true_flow(contraction_motion(shape, amp[t]), shape))[12:-12, 12:-12]
                rms.append(float(np.sqrt((e ** 2).sum(-1).mean())))
            print(f"peak {peak:g} px, noise {noise:g}: RMS endpoint error σ=0 {rms[0]:.4f} px, "
                  f"σ=0.8 {rms[1]:.4f} px")


if __name__ == "__main__":
    main()
