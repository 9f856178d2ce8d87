"""Fitting machinery on known problems: noise estimate, split, covariance, score test, library.

These use small analytic forward models (no network simulation), so they are fast and
isolate the statistics from the mechanics.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from napari_eht_vp.core.errors import InputError  # noqa: E402
from napari_eht_vp.core.fit import library  # noqa: E402
from napari_eht_vp.core.fit.optimiser import least_squares_fit  # noqa: E402
from napari_eht_vp.core.fit.diagnose import score_candidates  # noqa: E402
from napari_eht_vp.core.fit.problem import (  # noqa: E402
    FitProblem, FreeParam, Measured, Prediction, beat_frames, estimate_noise, split_frames,
)
from napari_eht_vp.core.twitch import HillTwitch  # noqa: E402


def _measured(disp, t, defl=None, k=None):
    T, N, _ = disp.shape
    return Measured(time_s=t, disp_um=disp, rest_um=np.column_stack([np.zeros(N), np.linspace(0, 500, N)]),
                    row=np.zeros(N, int), col=np.arange(N), axis_yx=np.array([0.0, 1.0]),
                    deflection_um=defl, stiffness_uN_per_um=k)


def _beating(fps=100.0, n=300, rate=1.0, sd=0.05, seed=0, N=6, rho=0.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    tw = HillTwitch(peak_kPa=1.0, rate_hz=rate, onset_s=0.2)
    s = tw.tension_kPa(t)
    prof = np.linspace(1, -1, N)
    disp = np.zeros((n, N, 2))
    disp[..., 1] = 5.0 * s[:, None] * prof[None]
    e = rng.normal(0, sd, disp.shape)
    if rho:
        for i in range(1, n):
            e[i] = rho * e[i - 1] + math.sqrt(1 - rho**2) * e[i]
    return t, disp + e, s


@pytest.mark.parametrize("sd", [0.02, 0.2])
def test_noise_estimate_recovers_white_noise_sigma(sd):
    t, disp, _ = _beating(sd=sd)
    nz = estimate_noise(_measured(disp, t))
    assert nz.sigma_disp_um == pytest.approx(sd, rel=0.15)
    assert nz.inflation < 1.5


def test_noise_estimate_detects_correlated_noise():
    t, disp, _ = _beating(sd=0.1, rho=0.7, n=400)
    nz = estimate_noise(_measured(disp, t))
    assert nz.sigma_disp_um == pytest.approx(0.1, rel=0.25)
    assert 0.45 < nz.rho < 0.85
    assert nz.inflation > 3


def test_beats_and_heldout_split():
    t, disp, s = _beating(n=300, rate=1.0)
    m = _measured(disp, t)
    b = beat_frames(s, 100.0)
    assert b.peaks.size == 3 and b.rate_hz == pytest.approx(1.0, rel=0.02)
    train, held, text = split_frames(m, b)
    # the held-out block is the last beat: it contains the last peak and none of the others
    assert held[b.peaks[-1]] and not held[b.peaks[:-1]].any()
    assert np.all(train == ~held) and "last beat" in text
    # one beat only: a contiguous block of 25 %
    t1, d1, s1 = _beating(n=120, rate=0.0)
    m1 = _measured(d1, t1)
    b1 = beat_frames(s1, 100.0)
    tr1, h1, text1 = split_frames(m1, b1)
    assert h1.sum() == 30 and h1[-30:].all() and "contiguous" in text1
    with pytest.raises(InputError):
        split_frames(m1, b1, heldout=1.5)


class _Linear:
    """disp = a·f(t)·profile + b·g(t)·profile2 (+ optional candidate c·h(t)·uniform)."""

    def __init__(self, t, N):
        self.t, self.N = t, N
        self.f = np.sin(2 * np.pi * t)
        self.g = np.cos(2 * np.pi * 1.5 * t)
        self.h = t - t.mean()
        self.p1 = np.linspace(-1, 1, N)
        self.p2 = np.linspace(-1, 1, N) ** 2

    def __call__(self, v):
        d = np.zeros((self.t.size, self.N, 2))
        d[..., 1] = v["a"] * self.f[:, None] * self.p1 + v["b"] * self.g[:, None] * self.p2
        d[..., 1] += v.get("rigid_drift.drift_x_um_s", 0.0) * self.t[:, None]
        d[..., 0] += v.get("rigid_drift.drift_y_um_s", 0.0) * self.t[:, None]
        return Prediction(d - d[0], None)


def test_covariance_matches_linear_theory():
    rng = np.random.default_rng(3)
    t = np.arange(200) / 100.0
    model = _Linear(t, 5)
    truth = {"a": 2.0, "b": -1.0}
    sd = 0.1
    pred = model(truth)
    est = []
    for seed in range(2):
        disp = pred.disp_um + np.random.default_rng(seed).normal(0, sd, pred.disp_um.shape)
        m = _measured(disp, t)
        prob = FitProblem.from_measured(m, model, heldout="none")
        prob.noise.sigma_disp_um, prob.noise.inflation = sd, 1.0
        free = [FreeParam("a", -10, 10, "lin", 1e-3), FreeParam("b", -10, 10, "lin", 1e-3)]
        fit = least_squares_fit(prob, free, {"a": 0.5, "b": 0.5})
        est.append(fit)
    # analytic σ of a: sd / sqrt(sum over the fitted y-x components of (f p1)²)
    X = (model.f[:, None] * model.p1[None]).ravel()
    sa = sd / math.sqrt(float(X @ X))
    for fit in est:
        assert fit.values["a"] == pytest.approx(2.0, abs=5 * sa)
        assert fit.sigma["a"] == pytest.approx(sa, rel=0.1)
    del rng


def test_score_test_finds_drift_and_not_on_null(monkeypatch):
    monkeypatch.setattr(library, "model_effect_specs", lambda: {})
    t = np.arange(200) / 100.0
    model = _Linear(t, 5)
    sd = 0.1
    free = [FreeParam("a", -10, 10, "lin", 1e-3), FreeParam("b", -10, 10, "lin", 1e-3)]
    for drift, expect in ((0.0, False), (0.5, True)):
        pred = model({"a": 2.0, "b": -1.0, "rigid_drift.drift_x_um_s": drift})
        disp = pred.disp_um + np.random.default_rng(1).normal(0, sd, pred.disp_um.shape)
        prob = FitProblem.from_measured(_measured(disp, t), model, heldout="none")
        prob.noise.sigma_disp_um, prob.noise.inflation = sd, 1.0
        fit = least_squares_fit(prob, free, {"a": 1.0, "b": 0.0})
        sc = {s.effect: s for s in score_candidates(prob, fit, ["rigid_drift"])}["rigid_drift"]
        if expect:
            assert sc.log10_p < -10
            assert sc.linear_values["rigid_drift.drift_x_um_s"] == pytest.approx(drift, rel=0.1)
        else:
            # under the null the statistic is χ²(2): p is not small
            assert sc.log10_p > -3


def test_library_matches_model_effects():
    from napari_eht_vp.core.model import EFFECTS

    for name, eff in library.FIT_EFFECTS.items():
        assert name in EFFECTS, name
        params = library.resolve_effect(name, {})
        for p in params:
            spec = EFFECTS[name].param_spec(p.name)
            assert p.null == spec.null
            assert spec.lower is None or p.lower >= spec.lower
            assert spec.upper is None or p.upper <= spec.upper
            assert p.step > 0
    # one-sided effects are recognised as such
    beta = library.resolve_effect("strain_stiffening", {})[0]
    assert beta.one_sided and beta.direction == 1.0
    slow = library.resolve_effect("activation_delay", {})[0]
    assert not slow.one_sided
    assert {"regional_contractility", "activation_delay", "strain_stiffening", "element_viscosity",
            "pillar_asymmetry", "rigid_drift", "anisotropy"} <= set(library.FIT_EFFECTS)


def test_register_effect_rejects_duplicates_and_bad_transform():
    e = library.FIT_EFFECTS["rigid_drift"]
    with pytest.raises(InputError):
        library.register_effect(e)
    with pytest.raises(InputError):
        library.register_effect(library.FitEffect("x_test", "m", (library.FitParam("p", "sqrt"),)))
    with pytest.raises(InputError):
        library.resolve_effect("no_such_effect")


def test_fit_and_diagnose_options_are_validated_params():
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions

    f = FitOptions(max_rows=5, heldout="0.3", force_weight="balanced")
    assert f.heldout == 0.3  # strings from the command line are parsed
    assert FitOptions.from_dict(f.to_dict()) == f
    d = DiagnoseOptions(max_effects=2)
    assert DiagnoseOptions.from_dict(d.to_dict()) == d
    for bad in (dict(max_rows=1), dict(heldout="last"), dict(heldout=0.95), dict(force_weight=-1),
                dict(force_weight="heavy"), dict(max_nfev=0), dict(E_kPa=0.0), dict(E_kPa=500.0),
                dict(E_min_kPa=50.0, E_max_kPa=20.0)):
        with pytest.raises(InputError):
            FitOptions(**bad)
    for bad in (dict(alpha=2.0), dict(n_refit=0), dict(min_z=-1)):
        with pytest.raises(InputError):
            DiagnoseOptions(**bad)
    with pytest.raises(InputError, match="unknown parameter"):
        FitOptions.from_dict({"max_row": 3})


def test_force_evidence_counts_only_the_misfit_above_its_honest_noise():
    """The force as its own evidence (docs/closed_loop.md §4): with the balanced weight, a refit
    that removes a force misfit far above the deflection noise is carried by it; a misfit of the
    size of the model's own discretisation error (Noise.deflection_rel_error) is not evidence;
    with pure noise weights the pooled χ² alone decides; worse displacements veto."""
    from types import SimpleNamespace

    from napari_eht_vp.core.fit.diagnose import force_evidence, paired_z
    from napari_eht_vp.core.fit.problem import Noise

    rng = np.random.default_rng(3)
    ref = rng.normal(size=2000)
    assert paired_z(ref, ref, 1.0) == 0.0
    assert paired_z(1.1 * ref, ref, 1.0) > 10 and paired_z(0.9 * ref, ref, 1.0) < -10

    T, N = 200, 6
    t = np.arange(T) / 50.0
    beat = np.clip(np.sin(2 * np.pi * t), 0, None)
    defl = np.column_stack([5.0 * beat, 8.0 * beat])  # µm
    disp = np.zeros((T, N, 2))
    sd, sdef = 0.05, 0.02
    meas_disp = disp + rng.normal(0, sd, disp.shape)
    meas_defl = defl + rng.normal(0, sdef, defl.shape)
    held = np.zeros(T, bool)
    held[150:] = True

    def problem(weight, rel=0.0):
        m = _measured(meas_disp, t, meas_defl, (2.0, 2.0))
        noise = Noise(sd, sdef, 0.0, 1.0, "test", deflection_rel_error=rel)
        return FitProblem(measured=m, model=None, noise=noise, train=~held, heldout=held, deflection_weight=weight)

    def fit(gain, disp_scale=0.0):
        return SimpleNamespace(prediction=Prediction(disp + disp_scale * rng.normal(0, sd, disp.shape), gain * defl))

    right, short = fit(1.0), fit(0.98)  # a 2 % short model force: 0.1-0.16 µm at peak, 5-8 σ of the tracking
    ok, text = force_evidence(problem(np.sqrt(N)), short, right, 0.10)
    assert ok and "force misfit above its noise" in text
    assert not force_evidence(problem(1.0), short, right, 0.10)[0]  # pure noise weights: pooled χ² only
    ok, text = force_evidence(problem(np.sqrt(N), rel=0.03), short, right, 0.10)  # within the model's own error
    assert not ok and "within its noise" in text
    worse = fit(1.0, disp_scale=1.0)  # the force fixed at the cost of the displacements
    ok, text = force_evidence(problem(np.sqrt(N)), short, worse, 0.10)
    assert not ok and "displacements z = +" in text


def test_refined_network_splits_bands_and_keeps_the_ends():
    """The discretisation estimate's finer grid: a band-centred rows × cols strip refined once is
    the 2·rows × (2·cols − 1) strip over the same length and width (same pillars)."""
    from napari_eht_vp.core.fit.base import refined_network
    from napari_eht_vp.core.model import Network

    coarse = Network.rectangular(5, 15, 600.0, 160.0, pillar_gap_um=700.0, origin_yx_um=(100.0, 100.0))
    want = Network.rectangular(10, 29, 600.0, 160.0, pillar_gap_um=700.0, origin_yx_um=(100.0, 100.0))
    fine = refined_network(coarse)
    order = np.lexsort((fine.col, fine.row))
    worder = np.lexsort((want.col, want.row))
    np.testing.assert_allclose(fine.positions_um[order], want.positions_um[worder], atol=1e-9)
    np.testing.assert_allclose(fine.pillar_left_um, want.pillar_left_um)
    h = fine.element_kind == 0
    assert np.isclose(np.sum(fine.width_um[h]) / (fine.n_cols - 1), 160.0)  # the same width
    holed = Network.from_grid(coarse.positions_um[1:], coarse.row[1:], coarse.col[1:], axis_yx=coarse.axis_yx,
                              pillar_left_um=coarse.pillar_left_um, pillar_right_um=coarse.pillar_right_um)
    assert refined_network(holed) is None


def test_the_fit_takes_no_jacobian_twice_at_its_solution(monkeypatch):
    """The covariance at the solution uses the Jacobian the optimiser took there (same numbers
    as recomputing it): every Jacobian a fit computes is at a different point."""
    from napari_eht_vp.core.fit import optimiser

    t = np.arange(200) / 100.0
    model = _Linear(t, 5)
    pred = model({"a": 2.0, "b": -1.0})
    disp = pred.disp_um + np.random.default_rng(0).normal(0, 0.1, pred.disp_um.shape)
    prob = FitProblem.from_measured(_measured(disp, t), model, heldout="none")
    free = [FreeParam("a", -10, 10, "lin", 1e-3), FreeParam("b", -10, 10, "lin", 1e-3)]
    points = []
    computed = optimiser.Objective._jac

    def counting(self, x, f0=None):
        points.append(np.array(x, float))
        return computed(self, x, f0)

    monkeypatch.setattr(optimiser.Objective, "_jac", counting)
    fit = least_squares_fit(prob, free, {"a": 0.5, "b": 0.5})
    assert len(points) >= 2
    assert all(not np.array_equal(p, q) for i, p in enumerate(points) for q in points[:i])
    x = np.array([fit.values["a"], fit.values["b"]])
    np.testing.assert_array_equal(points[-1], x)  # the last one at the solution, used for σ
    monkeypatch.setattr(optimiser.Objective, "_jac", computed)
    obj = optimiser.Objective(prob, free, fit.values)
    J = obj.jac(x)
    np.testing.assert_allclose(fit.jac, J, rtol=0, atol=0)


def test_context_scales_follow_the_measured_data():
    """The data's scales in FitProblem.context are computed once, and again when an array of
    the measured data is replaced."""
    t = np.arange(200) / 100.0
    model = _Linear(t, 5)
    pred = model({"a": 2.0, "b": -1.0})
    prob = FitProblem.from_measured(_measured(pred.disp_um.copy(), t), model, heldout="none")
    c1 = prob.context({"E_kPa": 12.0})
    assert c1["E_kPa"] == 12.0 and c1["peak_disp_um"] == pytest.approx(prob.measured.peak_disp_um())
    assert prob.context({})["peak_disp_um"] == c1["peak_disp_um"] and prob.context({})["E_kPa"] == 10.0
    prob.measured.disp_um = 3.0 * prob.measured.disp_um
    c2 = prob.context({})
    assert c2["peak_disp_um"] == pytest.approx(3.0 * c1["peak_disp_um"])
    assert c2["peak_strain"] == pytest.approx(max(3.0 * c1["peak_strain"], 1e-3))
