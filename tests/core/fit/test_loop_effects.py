"""Acceptance tests of the closed loop on simulated recordings with one undeclared effect.

Ground truth: the network model on a 5 × 15 grid (1.2 mm × 0.3 mm strip, 2.4 s, 2–3 beats at
100 fps) with a Hill twitch from measured-style metrics, an effect, Gaussian noise on every
VP position (0.05–0.1 µm) and 1.5 % noise on the pillar deflections. The fit uses a coarser
3 × 8 network (every other row/column), so the fitted model cannot reproduce the data
exactly (no inverse crime). The loop is never told which effect is present.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synth import make_run  # noqa: E402

from napari_eht_vp.core.fit import FitOptions, run_loop  # noqa: E402

#: the fitted network: every other row and column of the 5 × 15 truth grid
FIT = FitOptions(max_rows=3, max_cols=8)
GEOM = dict(rows=5, cols=15, length_um=1200.0, width_um=300.0, duration_s=2.4)

CASES = [
    # effect, parameters (small, large), tolerance on the recovered value (relative)
    ("regional_contractility", [{"transverse_gradient": 0.25}, {"transverse_gradient": -0.5}], 0.3),
    ("activation_delay", [{"slowness_ms_per_mm": 20.0}, {"slowness_ms_per_mm": -40.0}], 0.2),
    ("pillar_asymmetry", [{"stiffness_ratio_right_left": 1.4}, {"stiffness_ratio_right_left": 0.5}], 0.1),
    ("rigid_drift", [{"drift_y_um_s": 1.0, "drift_x_um_s": 2.0}, {"drift_y_um_s": -4.0, "drift_x_um_s": 6.0}], 0.15),
]


def _loop(effects, seed, sd_um=0.1, **kw):
    run, truth = make_run(effects, seed=seed, sd_um=sd_um, **{**GEOM, **kw})
    return run_loop(run, FIT), truth


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("magnitude", [0, 1])
@pytest.mark.parametrize("effect,values,tol", CASES, ids=[c[0] for c in CASES])
def test_loop_names_the_hidden_effect(effect, values, tol, magnitude, seed):
    truth_values = values[magnitude]
    rep, _ = _loop({effect: truth_values}, seed)
    assert rep.effects_added == [effect], rep.verdict
    assert rep.rms_after_um <= rep.rms_before_um / 3, (rep.rms_before_um, rep.rms_after_um)
    assert rep.heldout_rms_after_um < rep.heldout_rms_before_um
    for p, v in truth_values.items():
        got = rep.final_fit.values[f"{effect}.{p}"]
        assert got == pytest.approx(v, rel=tol, abs=0.05 * abs(v)), (p, got, v)
    # the uncertainty is reported and finite
    for p in truth_values:
        assert np.isfinite(rep.final_fit.sigma[f"{effect}.{p}"])


@pytest.mark.parametrize("seed", [3, 4])
def test_null_case_adds_nothing(seed):
    rep, _ = _loop(None, seed)
    assert rep.effects_added == [], rep.verdict
    assert rep.verdict == "no missing effect found"
    # the base model explains the data down to about the noise floor
    floor = rep.problem.noise.sigma_disp_um * np.sqrt(2)
    assert rep.rms_after_um < 2.0 * floor


def test_two_effects_both_found():
    rep, _ = _loop({"activation_delay": {"slowness_ms_per_mm": 30.0},
                    "pillar_asymmetry": {"stiffness_ratio_right_left": 1.5}}, seed=5)
    assert sorted(rep.effects_added) == ["activation_delay", "pillar_asymmetry"], rep.verdict
    assert rep.final_fit.values["activation_delay.slowness_ms_per_mm"] == pytest.approx(30.0, rel=0.2)
    assert rep.final_fit.values["pillar_asymmetry.stiffness_ratio_right_left"] == pytest.approx(1.5, rel=0.1)
    assert rep.rms_after_um <= rep.rms_before_um / 3
