"""Time per frame of every flow backend, cold vs warm start (plain script, not a test).

    python benchmarks/bench_flow.py [--frames N] [--sizes 128x448,512x512] [--real]

For each size a synthetic beating sequence (band-limited texture, EHT-like contraction with a
peak of 3 % of the width, ~6–15 px) is streamed through :func:`iter_flows` in reference mode
with and without warm start; reported: seconds per frame, TV-L1 inner iterations per frame,
RMS endpoint error against the analytic truth (interior). ``--real`` also times the real
512×512 microbundle recording in ../shared/data (if present).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests" / "core" / "flow"))

from conftest import Texture, beat_amplitude, contraction_motion, render_sequence, true_flow  # noqa: E402

from napari_eht_vp.core.flow import FlowParams, compute_flow, iter_flows  # noqa: E402


def _sequence(shape, n_frames):
    peak = 0.03 * shape[1]
    # one twitch of ~n_frames·0.6 frames (≈ 0.4 s at 30 fps): increments up to ~0.3·peak per frame
    amp = beat_amplitude(n_frames, [2], max(6, int(0.6 * n_frames)), peak)
    return amp, render_sequence(Texture(seed=3), shape, amp, noise=0.3)


def _run(frames, amp, shape, params, warm):
    info = {}
    t0 = time.perf_counter()
    errs = []
    for t, f in iter_flows(frames, params, reference=0, info=info, warm_start=warm):
        T = true_flow(contraction_motion(shape, amp[t]), shape) if amp[t] else np.zeros_like(f)
        e = (f - T)[12:-12, 12:-12]
        errs.append(np.sqrt((e ** 2).sum(-1).mean()))
    dt = time.perf_counter() - t0
    n = len(frames) - 1  # the reference frame costs nothing
    its = info["iterations"]
    return dt / n, (np.mean(list(its.values())) if its else float("nan")), float(np.max(errs))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=18)
    ap.add_argument("--sizes", default="128x448,512x512")
    ap.add_argument("--methods", default="tvl1,dis,farneback")
    ap.add_argument("--real", action="store_true")
    args = ap.parse_args(argv)
    import numba
    print(f"numba threads {numba.get_num_threads()}, cpus {os.cpu_count()}")
    # compile once outside the timings
    warm_img = np.random.default_rng(0).random((32, 32)).astype(np.float32)
    compute_flow(warm_img, warm_img)
    rows = []
    for size in args.sizes.split(","):
        shape = tuple(int(v) for v in size.lower().split("x"))
        amp, frames = _sequence(shape, args.frames)
        for method in args.methods.split(","):
            p = FlowParams(method=method)
            for warm in (False, True):
                spf, its, err = _run(frames, amp, shape, p, warm)
                rows.append((f"{shape[0]}x{shape[1]}", method, "warm" if warm else "cold", spf, its, err))
                print(f"{rows[-1][0]:>8} {method:>9} {rows[-1][2]:>4}: {spf * 1e3:8.1f} ms/frame, "
                      f"iterations/frame {its:6.1f}, max RMS EPE {err:.4f} px (peak {amp.max():.1f} px)",
                      flush=True)
    if args.real:
        path = HERE.parent.parent / "shared" / "data" / "microbundle_real_100f.tif"
        if path.exists():
            import tifffile
            data = tifffile.imread(path)[:30]
            for method in args.methods.split(","):
                for warm in (False, True):
                    info = {}
                    t0 = time.perf_counter()
                    for _ in iter_flows(data, FlowParams(method=method), reference=0, info=info, warm_start=warm):
                        pass
                    spf = (time.perf_counter() - t0) / (len(data) - 1)
                    its = np.mean(list(info["iterations"].values())) if info["iterations"] else float("nan")
                    print(f"real 512x512 {method:>9} {'warm' if warm else 'cold'}: {spf * 1e3:8.1f} ms/frame, "
                          f"iterations/frame {its:6.1f}", flush=True)
        else:
            print(f"(real data not found at {path})")
    return rows


if __name__ == "__main__":
    main()
