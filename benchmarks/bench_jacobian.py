"""The fit's Jacobian: a model run per column vs one pass of forward sensitivities (plain script,
not a test; figures in docs/performance.md, "loop").

    python benchmarks/bench_jacobian.py RUN_DIR LOOP_DIR [--repeats 3]

RUN_DIR: an ``eht-vp track`` run folder (e.g. of the shared real movie); LOOP_DIR: the
``eht-vp loop`` output on it (its report.json gives the final fit's values and free
parameters). At those values the weighted Jacobian of the final fit is computed three ways —
forward differences from a model run per column (``Objective.use_tangents = False``, the runs
on the problem's threads, the model's memo emptied first), the same columns from one pass of forward sensitivities
(``predict_near``: each stepped point its own run to the integrator's tolerance), and the
first-order sensitivities alone — and timed (process CPU and wall). Printed: CPU/wall per
Jacobian, one model run for scale, and the largest relative column difference from the
run-per-column Jacobian. The machine's load average is printed with the timings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from napari_eht_vp.core.fit.base import build_problem  # noqa: E402
from napari_eht_vp.core.fit.diagnose import effect_free_params  # noqa: E402
from napari_eht_vp.core.fit.optimiser import Objective  # noqa: E402
from napari_eht_vp.core.fit.options import FitOptions  # noqa: E402
from napari_eht_vp.core.fit.problem import base_free_params  # noqa: E402
from napari_eht_vp.core.rundir import read_run  # noqa: E402


def final_fit_params(problem, report: dict):
    """(values, free parameters) of the loop report's final fit."""
    fit = report["final_fit"]
    values = {**problem.fixed, **fit["values"]}
    names = [p["name"] for p in fit["parameters"] if p.get("sigma") is not None]
    free = [p for p in base_free_params(values, fit_rate=True, fit_k=False, fit_E="E_kPa" in names) if p.key in names]
    for effect in report["effects_added"]:
        specs = effect_free_params(problem, values, effect)
        for key in names:
            if key.startswith(effect + "."):
                like = [p for p in specs if p.key == key] or specs[:1]  # a field's other layout: same range
                free.append(dataclasses.replace(like[0], key=key))
    return values, free


def timed(fn, repeats):
    best = None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        c, w = time.process_time() - c0, time.perf_counter() - w0
        best = (c, w) if best is None or c < best[0] else best
    return out, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("loop_dir")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    report = json.loads((Path(a.loop_dir) / "report.json").read_text())
    problem = build_problem(read_run(a.run_dir), FitOptions())
    values, free = final_fit_params(problem, report)
    obj = Objective(problem, free, values)
    x = np.asarray([p.to_theta(values[p.key]) for p in free])
    f0 = obj.fun(x)
    model = problem.model
    print(f"{len(free)} free parameters, {f0.size} residuals; load {os.getloadavg()[0]:.1f}")
    _, (c_run, w_run) = timed(lambda: model._simulate(values), a.repeats)
    print(f"one model run: CPU {1e3 * c_run:.1f} ms, wall {1e3 * w_run:.1f} ms")

    def run_per_column():
        with model._memo_lock:  # the model memoises its runs: time real runs
            model._memo.clear()
            model._memo_bytes = 0
        return obj.jac(x, f0)

    Objective.use_tangents = False
    J_fd, (c_fd, w_fd) = timed(run_per_column, a.repeats)
    Objective.use_tangents = True
    J_ex, (c_ex, w_ex) = timed(lambda: obj.jac(x, f0), a.repeats)
    exact = model.predict_linearised

    def first_order():
        model.predict_linearised = lambda v, vs: exact(v, vs, exact=False)
        try:
            return obj.jac(x, f0)
        finally:
            del model.predict_linearised

    J_lin, (c_lin, w_lin) = timed(first_order, a.repeats)
    scale = np.linalg.norm(J_fd, axis=0)
    for name, J, c, w in (("run per column", J_fd, c_fd, w_fd), ("sensitivities, exact", J_ex, c_ex, w_ex),
                          ("sensitivities, first order", J_lin, c_lin, w_lin)):
        dev = float(np.max(np.linalg.norm(J - J_fd, axis=0) / np.maximum(scale, 1e-300)))
        print(f"{name:28s} CPU {c:6.3f} s ({c / c_run:5.1f} runs)  wall {w:6.3f} s  "
              f"max column deviation {dev:.2e}  (load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
