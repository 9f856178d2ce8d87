"""Timing of the synthetic-recording generator (plain script; not collected by pytest).

    python benchmarks/bench_synthetic.py [--repeat N]

Prints wall-clock seconds (single process) for:
* ``sample_recording()`` (60 frames of 200 × 500 px, the napari sample),
* ``generate`` of 60 frames of 200 × 500 px with a 2 px and a 15 px analytic twitch,
* ``generate`` of 100 frames of 512 × 512 px (the size of the real example recording),
* reading back the saved TIFF with ``read_video`` (memory-mapped) and touching every frame.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate, sample_recording
from napari_eht_vp.core.video import read_video


def _best(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    generate(SyntheticParams(shape_yx=(40, 100), n_frames=2))  # warm-up (numba compile / cache load)

    t, _ = _best(sample_recording, args.repeat)
    print(f"sample_recording() 60x200x500: {t:.2f} s")
    for peak in (2.0, 15.0):
        p = SyntheticParams(n_frames=60)
        t, rec = _best(lambda: generate(p, AnalyticContraction(p, peak_displacement_px=peak)), args.repeat)
        print(f"generate 60x200x500, peak {peak:g} px: {t:.2f} s "
              f"({1e3 * t / 60:.1f} ms/frame, inverse map <= {rec.info['max_inverse_iterations']} iterations)")
    p = SyntheticParams(shape_yx=(512, 512), n_frames=100, fps=30.0, pillar_left_yx=(256, 58),
                        pillar_right_yx=(256, 456), pillar_radius_px=45, tissue_width_px=110)
    t, rec = _best(lambda: generate(p, AnalyticContraction(p, peak_displacement_px=2.0)), 1)
    print(f"generate 100x512x512: {t:.2f} s ({1e3 * t / 100:.1f} ms/frame)")
    with tempfile.TemporaryDirectory() as d:
        out = rec.save(d)
        t0 = time.perf_counter()
        v = read_video(out / "video.tif")
        s = 0.0
        for i in range(v.n_frames):
            s += float(np.asarray(v.data[i], dtype=np.float64).mean())
        print(f"read_video + touch 100 frames of 512x512 ({v.metadata.get('storage')}): {time.perf_counter() - t0:.3f} s")


if __name__ == "__main__":
    main()
