"""Accuracy and speed of VP tracking and pillar tracking on synthetic ground truth.

Plain script (not collected by pytest): ``python benchmarks/bench_tracking.py [--quick]``.
Prints Markdown tables; the numbers in docs/tracking.md come from it.

* Pillars: deflection RMS error (px) over all frames and the relative error of the peak force
  for each method (template, phase, flow with DIS and TV-L1) at several peak deflections
  and noise levels.
* VPs: position RMS error (px), split into edge rows and interior rows, for each flow method
  with and without the local affine refinement, and the wall time per frame.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.particles import GridParams, make_grid
from napari_eht_vp.core.pillars import PillarParams, track_pillars
from napari_eht_vp.core.roi import roi_bbox, roi_mask
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.tracking import track_points
from napari_eht_vp.core.twitch import HillTwitch


def recording(peak_px, noise, n_frames=40, seed=1):
    sp = SyntheticParams(shape_yx=(160, 420), n_frames=n_frames, fps=100.0, noise_sigma=noise, seed=seed)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    return generate(sp, AnalyticContraction(sp, peak_displacement_px=peak_px, twitch=tw))


def bench_pillars(peaks, noises):
    print("\n### Pillars (160 × 420 px, 40 frames; error of the inward deflection)\n")
    print("| peak px | noise | method | RMS error px | max error px | peak force error % | time s |")
    print("|---|---|---|---|---|---|---|")
    for noise in noises:
        for peak in peaks:
            rec = recording(peak, noise, seed=3)
            sp = rec.params
            dl, dr = rec.truth.inward_deflection_px()
            for name, kw in (("template", dict(method="template")),
                             ("phase (r = R/2)", dict(method="phase", radius_px=0.5 * sp.pillar_radius_px)),
                             ("flow DIS", dict(method="flow")), ("flow TV-L1", dict(method="flow"))):
                fp = FlowParams(method="tvl1" if "TV-L1" in name else "dis")
                t0 = time.perf_counter()
                pt = track_pillars(rec.frames, PillarParams(**sp.pillar_points(), **kw), 0, sp.fps, sp.pixel_size_um,
                                   flow_params=fp)
                dt = time.perf_counter() - t0
                e = np.concatenate([pt.deflection_px[:, 0] - dl, pt.deflection_px[:, 1] - dr])
                pk = (pt.deflection_px.max(0).mean() - 0.5 * (dl.max() + dr.max())) / (0.5 * (dl.max() + dr.max()))
                print(f"| {peak:g} | {noise:g} | {name} | {np.sqrt((e ** 2).mean()):.4f} | {np.abs(e).max():.4f} | "
                      f"{100 * pk:+.2f} | {dt:.1f} |")


def bench_vps(peaks, noises, methods, inset=5.0):
    print(f"\n### Virtual particles (5 × 20 grid, inset {inset:g} px, 40 frames, reference mode)\n")
    print("| peak px | noise | flow | refine | RMS px | edge rows RMS | interior RMS | max px | s/frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    for noise in noises:
        for peak in peaks:
            rec = recording(peak, noise)
            sp = rec.params
            roi = sp.roi_polygon()
            g = make_grid(roi, sp.axis_yx, GridParams(5, 20, inset_px=inset), shape_yx=sp.shape_yx)
            bbox = roi_bbox(roi, sp.shape_yx, 16)
            mask = roi_mask(roi, sp.shape_yx)
            true = rec.truth.positions_px(g.positions_px)
            edge = (g.row == 0) | (g.row == g.n_rows - 1)
            for m in methods:
                for refine in (False, True):
                    t0 = time.perf_counter()
                    res = track_points(rec.frames, g.positions_px, FlowParams(method=m, reference_frame=0), bbox,
                                       refine=refine, mask=mask, quality=False)
                    dt = (time.perf_counter() - t0) / sp.n_frames
                    e2 = ((res.positions_px - true) ** 2).sum(-1)
                    print(f"| {peak:g} | {noise:g} | {m} | {'yes' if refine else 'no'} | {np.sqrt(e2.mean()):.4f} | "
                          f"{np.sqrt(e2[:, edge].mean()):.4f} | {np.sqrt(e2[:, ~edge].mean()):.4f} | "
                          f"{np.sqrt(e2.max()):.3f} | {dt:.3f} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer cases")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if args.quick:
        bench_pillars([1.5], [0.003])
        bench_vps([8.0], [0.002], ["tvl1"])
    else:
        bench_pillars([1.0, 2.0, 6.0, 12.0], [0.0, 0.003])
        bench_vps([5.0, 8.0, 15.0], [0.0, 0.002], ["tvl1", "dis", "farneback"])


if __name__ == "__main__":
    main()
