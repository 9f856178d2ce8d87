"""A fitted E that an added effect drives to an edge of its plausible range is not reported as
determined (issue 10 item 3): the refit is redone with E held — at the user's prior when one is
given, else where the last fit that determined E put it, else at the default prior — and the reason is kept in
``fit.held`` (the report's 'held, not fitted' row and the loop's verdict).

Network truth on a 3 × 8 strip (E = 8 kPa, a calibrated pillar: E is separable in the base fit);
the plausible range is set to end just above the base fit's E, so any refit that moves E upwards
ends at its edge (the loop passes the last fit that determined E as ``E_hold``). Without the E rule (no ``fit_options``) the same refit reports E at the edge as
fitted, with a σ."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from synth import make_run  # noqa: E402

from napari_eht_vp.core.fit import FitOptions  # noqa: E402
from napari_eht_vp.core.fit.base import build_problem, fit_base  # noqa: E402
from napari_eht_vp.core.fit.diagnose import refit_with, score_candidates  # noqa: E402

GEOM = dict(rows=3, cols=8, length_um=1200.0, width_um=300.0, duration_s=2.4, twitch="gamma")


@pytest.fixture(scope="module")
def base():
    # a stiffer right pillar that the base model lacks: its refit moves E
    run, _ = make_run({"pillar_asymmetry": {"stiffness_ratio_right_left": 1.6}}, seed=7, sd_um=0.1, **GEOM)
    opt = FitOptions(max_rows=3, max_cols=8)
    problem = build_problem(run, opt)
    fit = fit_base(problem, opt)
    assert "E_kPa" in fit.free and not fit.held  # separable in the base fit: fitted
    return problem, fit


def test_E_at_the_edge_of_its_range_is_held_and_said(base):
    problem, fit = base
    E_base = fit.values["E_kPa"]
    score = score_candidates(problem, fit, ["pillar_asymmetry"])[0]
    free = refit_with(problem, fit, score)  # no E rule: E free
    E_free = free.fit.values["E_kPa"]
    assert abs(E_free / E_base - 1) > 0.05, (E_base, E_free)  # the effect moves E
    # a range whose edge the refit's E runs into
    lo, hi = (0.5 * E_base, 1.03 * E_base) if E_free > E_base else (0.97 * E_base, 2.0 * E_base)
    opt = FitOptions(max_rows=3, max_cols=8, E_min_kPa=lo, E_max_kPa=hi)
    out = refit_with(problem, fit, score, fit_options=opt, E_hold=(E_base, "where the base model determined it"))
    assert "E_kPa" not in out.fit.free and "E_kPa" not in out.fit.sigma
    why = out.fit.held["E_kPa"]
    assert "with pillar_asymmetry, E ran to the" in why and "not determined" in why, why
    assert "where the base model determined it" in why, why
    assert out.fit.values["E_kPa"] == pytest.approx(E_base)  # the base's E, not the edge
    assert "E ran to the" in out.reason
    # nothing determined E before: the (default) prior
    out_d = refit_with(problem, fit, score, fit_options=opt)
    assert out_d.fit.values["E_kPa"] == pytest.approx(opt.E_prior_kPa) and "the prior (default" in out_d.fit.held["E_kPa"]
    # the effect is still found with E held (k_R/k_L 1.6)
    assert out.fit.values["pillar_asymmetry.stiffness_ratio_right_left"] == pytest.approx(1.6, rel=0.1)
    # a given prior is where E is held then
    opt_p = FitOptions(max_rows=3, max_cols=8, E_min_kPa=lo, E_max_kPa=hi, E_kPa=hi)
    out_p = refit_with(problem, fit, score, fit_options=opt_p)
    assert out_p.fit.values["E_kPa"] == pytest.approx(hi) and "the prior (given)" in out_p.fit.held["E_kPa"]
