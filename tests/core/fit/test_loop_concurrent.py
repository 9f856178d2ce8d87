"""The refits of a loop step run side by side on threads (loop._StepRefits): the loop's
decisions, values and counts are the ones of refitting one after another."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synth import make_run  # noqa: E402

from napari_eht_vp.core.fit import FitOptions, run_loop  # noqa: E402
from napari_eht_vp.core.fit.base import build_problem  # noqa: E402

FIT = FitOptions(max_rows=3, max_cols=8)


def _refits(rep):
    return [[(r.effect, r.accepted, r.reason, r.fit.nfev, dict(r.fit.values)) for r in s.refits] for s in rep.steps]


def test_concurrent_refits_decide_as_one_after_another():
    run, _ = make_run({"activation_delay": {"slowness_ms_per_mm": 30.0},
                       "pillar_asymmetry": {"stiffness_ratio_right_left": 1.5}},
                      seed=5, sd_um=0.1, rows=3, cols=8, length_um=1200.0, width_um=300.0, duration_s=2.4,
                      twitch="gamma")
    reps = {}
    for workers in (1, None):
        problem = build_problem(run, FIT)
        problem.workers = workers
        reps[workers] = run_loop(problem=problem, fit_options=FIT)
    one, many = reps[1], reps[None]
    assert sorted(one.effects_added) == ["activation_delay", "pillar_asymmetry"], one.verdict
    # several refits in a step, a joint one among them: something ran side by side
    assert max(len(s.refits) for s in many.steps) >= 3
    assert any(len(r.effects) == 2 for s in many.steps for r in s.refits)
    assert many.verdict == one.verdict
    assert many.effects_added == one.effects_added
    assert _refits(many) == _refits(one)
    assert many.final_fit.values == one.final_fit.values
    assert many.problem.n_calls == one.problem.n_calls
