"""Timing and accuracy of the network model (plain script, not a test).

    python benchmarks/bench_model.py [--repeat 20] [--rows 5 --cols 20]

Reports the wall time of one beat (1 s at 100 fps output) of a rows × cols network for the
default implicit integrator (BDF2, numba kernels), the scipy reference path, backward Euler
and forward Euler at half its stable step, with and without effects, plus the accuracy of the
default time step against a fine-step reference (max node-displacement and peak-force error).
Target (fitter budget): ≤ 50 ms per beat for 5 × 20. Medians of wall-clock and process CPU
time are printed (the CPU time is the better number on a shared, loaded machine).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from napari_eht_vp.core.model import ModelParams, Network, simulate, stable_dt_explicit

EFFECTS = {
    "regional_contractility": {"transverse_gradient": 0.2},
    "activation_delay": {"slowness_ms_per_mm": 5.0},
    "strain_stiffening": {"beta": 10.0},
    "element_viscosity": {"eta_kPa_s": 0.5},
    "pillar_asymmetry": {"stiffness_ratio_right_left": 1.3},
    "anisotropy": {"transverse_ratio": 0.7},
}


def timeit(fn, repeat):
    fn()  # warm-up (numba compilation / caches)
    ts, cs = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return float(np.median(ts)), float(np.median(cs)), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--rows", type=int, default=5)
    ap.add_argument("--cols", type=int, default=20)
    a = ap.parse_args(argv)
    net = Network.rectangular(a.rows, a.cols, 1000.0, 300.0)
    t = np.arange(100) / 100.0
    base = ModelParams()
    dtc = stable_dt_explicit(net, base, t)
    cases = {
        "implicit BDF2 (default, numba)": (base, "auto"),
        "implicit BDF2, all effects": (base.replace(effects=EFFECTS), "auto"),
        "implicit BDF2 (scipy reference)": (base, "scipy"),
        "backward Euler (numba)": (base.replace(implicit_order=1), "auto"),
        f"explicit Euler, dt = dt_stable/2 = {dtc / 2 * 1e3:.2f} ms": (base.replace(integrator="explicit"), "auto"),
    }
    print(f"network {a.rows} x {a.cols}: {net.n_nodes} nodes, {net.n_elements} elements; one beat, 100 output frames")
    for name, (p, backend) in cases.items():
        rep = a.repeat if backend != "scipy" else max(3, a.repeat // 5)
        med, cpu, r = timeit(lambda p=p, backend=backend: simulate(net, p, t, backend=backend), rep)
        it = r.info
        extra = f"steps {it.get('n_steps')}, Newton its {it.get('newton_iterations', '-')}, factorisations {it.get('factorisations', '-')}"
        print(f"  {name:48s} wall {med * 1e3:7.2f} ms  CPU {cpu * 1e3:6.2f} ms  {extra}")
    ref = simulate(net, base.replace(dt_s=1e-4), t)
    for dt in (0.01, 0.005, 0.0025):
        for order in (2, 1):
            r = simulate(net, base.replace(dt_s=dt, implicit_order=order), t)
            e = np.abs(r.displacement_um - ref.displacement_um).max() / np.abs(ref.displacement_um).max()
            ef = abs(r.force_uN.max() - ref.force_uN.max()) / ref.force_uN.max()
            print(f"  accuracy dt = {dt * 1e3:4.1f} ms, {'BDF2' if order == 2 else 'BE  '}: max displacement error "
                  f"{e * 100:6.3f} % of peak, peak force error {ef * 100:6.3f} %")


if __name__ == "__main__":
    main()
