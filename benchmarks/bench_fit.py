"""Timing of the base fit and the closed loop (plain script; not collected by pytest).

    python benchmarks/bench_fit.py            # 5 × 15 fitted grid, 2.6 s at 100 fps (3 beats)

Prints wall time, model runs and time per model run for: the base fit, the loop on a null
recording, and the loop on a recording with an activation delay. Ground truth is simulated on a
9 × 29 grid and the fit subsamples it to 5 × 15.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "core" / "fit"))

from synth import make_run  # noqa: E402

from napari_eht_vp.core.fit import FitOptions, fit_base, run_loop  # noqa: E402


def main() -> None:
    opt = FitOptions(max_rows=5, max_cols=15)
    geom = dict(rows=9, cols=29, length_um=1200.0, width_um=300.0, duration_s=2.6)
    run, _ = make_run(None, seed=0, **geom)
    t = time.perf_counter()
    fit = fit_base(run, opt)
    dt = time.perf_counter() - t
    n = fit.problem.n_calls
    print(f"base fit (5x15, {run.tracks.n_frames} frames): {dt:.1f} s, {n} model runs, {1e3 * dt / n:.0f} ms/run")
    for name, eff in (("null", None), ("activation_delay 30 ms/mm", {"activation_delay": {"slowness_ms_per_mm": 30.0}})):
        run, _ = make_run(eff, seed=1, **geom)
        t = time.perf_counter()
        rep = run_loop(run, opt)
        dt = time.perf_counter() - t
        n = rep.problem.n_calls
        print(f"loop, {name}: {dt:.1f} s, {n} model runs ({1e3 * dt / n:.0f} ms/run); added {rep.effects_added}")


if __name__ == "__main__":
    main()
