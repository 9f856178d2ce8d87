"""Background drift measurement (core/background.py): CPU per frame and accuracy (plain script,
not a test; figures in docs/performance.md).

    python benchmarks/bench_background.py [--frames 100] [--save OUT.json] [--compare OTHER.json]

* speed: the 560 × 1280 px frames of ``bench_speed.py scale`` (ROI ≈ 1000 × 400 px, the
  background in the strips above and below), ``--frames`` frames, reference frame in the middle;
* accuracy: the faint-background case of ``tests/core/test_background.py`` (texture contrast
  0.3 % under 0.4 % noise, drift (−0.9, 2.0) µm/s): velocity error (%) and shift RMS vs truth.

``--save`` writes both results (``BackgroundMotion.to_dict``) for ``--compare`` against another
checkout's run (``PYTHONPATH=OTHER/src``): the largest differences are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def scaling_case(n_frames: int):
    """Frames and parameters of the ``bench_speed.py scale`` recording (in memory, not saved)."""
    from bench_speed import SCALE_SHAPE

    from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
    from napari_eht_vp.core.twitch import HillTwitch

    sp = SyntheticParams(shape_yx=SCALE_SHAPE, n_frames=int(n_frames), fps=50.0, noise_sigma=0.004, seed=3,
                         pillar_left_yx=(280.0, 70.0), pillar_right_yx=(280.0, 1210.0), tissue_width_px=400.0,
                         tissue_end_width_px=330.0)
    tw = HillTwitch.from_metrics(0.12, 0.1, 0.2, rate_hz=1.0, onset_s=0.05)
    rec = generate(sp, AnalyticContraction(sp, peak_displacement_px=8.0, twitch=tw))
    return rec.frames, sp


def faint_case():
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.model.source import NetworkSource
    from napari_eht_vp.core.synthetic import SyntheticParams, generate
    from napari_eht_vp.core.twitch import HillTwitch

    sp = SyntheticParams(shape_yx=(180, 420), n_frames=60, fps=50.0, seed=7, noise_sigma=0.004,
                         background_texture_contrast=0.003, pillar_left_yx=(90.0, 60.0),
                         pillar_right_yx=(90.0, 360.0), tissue_width_px=50.0, tissue_end_width_px=90.0)
    mp = ModelParams(E_kPa=15.0, thickness_um=80.0, pillar_k_uN_per_um=2.677,
                     twitch=HillTwitch(peak_kPa=1.5, rate_hz=1.0, onset_s=0.25),
                     effects={"rigid_drift": {"drift_y_um_s": -0.9, "drift_x_um_s": 2.0},
                              "activation_delay": {"slowness_ms_per_mm": -35.0}})
    rec = generate(sp, NetworkSource(sp, mp, rows=5, cols=16))
    return rec, sp, np.array([-0.9, 2.0])


def main(argv=None):
    from napari_eht_vp.core.background import background_mask, measure_background_motion

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--save", default=None)
    ap.add_argument("--compare", default=None)
    args = ap.parse_args(argv)
    print(f"machine: {os.cpu_count()} CPUs, load {os.getloadavg()}, {time.strftime('%Y-%m-%d %H:%M')}")
    out = {}
    frames, sp = scaling_case(args.frames)
    mask = background_mask(sp.shape_yx, sp.roi_polygon(), np.array(sp.pillar_centres_yx()), sp.pillar_radius_px)
    measure_background_motion(frames[:5], 2, mask)  # compiled kernels loaded, not timed
    ref = args.frames // 2
    c0, t0 = time.process_time(), time.perf_counter()
    bm = measure_background_motion(frames, ref, mask)
    c1, t1 = time.process_time(), time.perf_counter()
    print(f"scaling recording {args.frames} frames of {sp.shape_yx[0]} × {sp.shape_yx[1]} px, {bm.n_pixels} px "
          f"registered: CPU {(c1 - c0) / args.frames * 1e3:.1f} ms/frame, wall {(t1 - t0) / args.frames * 1e3:.1f} "
          f"ms/frame (load {os.getloadavg()[0]:.1f})")
    out["scale"] = bm.to_dict(sp.fps, sp.pixel_size_um)
    rec, fsp, vt = faint_case()
    fr = np.stack([rec.video.frame(i) for i in range(rec.video.n_frames)])
    fmask = background_mask(fsp.shape_yx, fsp.roi_polygon(), np.array(fsp.pillar_centres_yx()), fsp.pillar_radius_px)
    c0 = time.process_time()
    fb = measure_background_motion(fr, 0, fmask)
    cpu = (time.process_time() - c0) / fr.shape[0] * 1e3
    est = fb.velocity_estimate(fsp.fps, fsp.pixel_size_um)
    true = rec.truth.global_shift_px - rec.truth.global_shift_px[0]
    err = 100 * (est["velocity_um_s"] - vt) / vt
    print(f"faint background: CPU {cpu:.1f} ms/frame; velocity {np.round(est['velocity_um_s'], 4)} µm/s vs {vt} "
          f"({np.round(err, 2)} %), ± {np.round(est['sigma_um_s'], 4)}; shift RMS vs truth "
          f"{np.sqrt(np.mean((fb.shift_px - true) ** 2)):.4f} px")
    out["faint"] = fb.to_dict(fsp.fps, fsp.pixel_size_um)
    if args.save:
        Path(args.save).write_text(json.dumps(out))
    if args.compare:
        other = json.loads(Path(args.compare).read_text())
        for case in out:
            for k in ("shift_px", "velocity_um_s", "velocity_sigma_um_s", "region_sigma_px", "noise_level"):
                a, b = np.asarray(out[case][k], float), np.asarray(other[case][k], float)
                print(f"{case} {k}: max |difference| {np.nanmax(np.abs(a - b)):.3g} (max |value| "
                      f"{np.nanmax(np.abs(a)):.3g})")


if __name__ == "__main__":
    main()
