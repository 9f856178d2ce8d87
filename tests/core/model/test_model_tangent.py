"""Forward sensitivities of the implicit integrator (integrate.linearised_runs), checked against
simulations of the perturbed parameter sets for every library effect and the base parameters."""

import dataclasses

import numpy as np
import pytest

from napari_eht_vp.core.model import EFFECTS, ModelParams, simulate
from napari_eht_vp.core.model.integrate import linearised_runs
from napari_eht_vp.core.twitch import HillTwitch

T_S = np.arange(36) / 30.0
TWITCH = HillTwitch(peak_kPa=2.0, rate_hz=1.5, onset_s=0.1)


def _effect_cases():
    """(name, effects at the base, effects of the variant) for every scalar parameter of every
    library effect: once away from its null, once stepping off the null (the effect absent at the
    base: a change of the model's structure, e.g. the transverse elements becoming active)."""
    cases = []
    for name, spec in EFFECTS.items():
        params = dict(spec.parameters or {})
        if name == "contractility_field":
            params = {"m3x3_1_1": dataclasses.replace(next(iter(params.values())), null=1.0, lower=1e-8, upper=5.0)
                      } if params else {}
        for p, ps in params.items():
            null = float(ps.null)
            span = float(ps.upper) - float(ps.lower)
            on = null + 0.05 * span if null + 0.05 * span <= ps.upper else null - 0.05 * span
            step = min(1e-3 * span, 1e-2 * max(abs(on), 0.1))  # ~1 %: a Jacobian's step
            others = {q: float(qs.null) for q, qs in params.items() if q != p}
            cases.append((f"{name}.{p}", {name: {**others, p: on}}, {name: {**others, p: on + step}}))
            step = min(1e-3 * span, 1e-2 * max(abs(null), 0.1))
            toward = step if null + step <= ps.upper else -step
            cases.append((f"{name}.{p}@null", {}, {name: {**others, p: null + toward}}))
    return cases


FIELD_CASES = [
    ("contractility_field.m3x3_1_1", {"contractility_field": {"m3x3_1_1": 1.5}}, {"contractility_field": {"m3x3_1_1": 1.51}}),
    ("activation_field.t3x3_0_2", {"activation_field": {"t3x3_0_2": 4.0}}, {"activation_field": {"t3x3_0_2": 4.2}}),
]

BASE_CASES = [
    ("E_kPa", dict(E_kPa=12.0), dict(E_kPa=12.12)),
    ("gamma", dict(gamma_uN_s_per_um=0.002), dict(gamma_uN_s_per_um=0.00202)),
    ("pillar_k", dict(pillar_k_uN_per_um=2.0), dict(pillar_k_uN_per_um=2.02)),
    ("peak_kPa", dict(twitch=TWITCH), dict(twitch=dataclasses.replace(TWITCH, peak_kPa=2.02))),
    ("onset_s", dict(twitch=TWITCH), dict(twitch=dataclasses.replace(TWITCH, onset_s=0.101))),
    ("rise_s", dict(twitch=TWITCH), dict(twitch=dataclasses.replace(TWITCH, rise_s=TWITCH.rise_s * 1.01))),
]


def _check(strip, p0, p1, label):
    states: dict = {}
    r0 = simulate(strip, p0, T_S, element_forces=False, _states=states)
    assert states, "the compiled implicit run hands its step states over"
    r1 = simulate(strip, p1, T_S, element_forces=False)
    exact = linearised_runs(strip, states, [p1])[0]
    first = linearised_runs(strip, states, [p1], exact=False)[0]
    d_run = r1.positions_um - r0.positions_um
    scale = float(np.abs(d_run).max())
    assert scale > 1e-6, f"{label}: the step changes the motion"
    # exact: the run of the variant, to the integrator's Newton tolerance (1e-10 µm)
    assert np.abs(exact.positions_um - r1.positions_um).max() < 1e-8, label
    assert np.abs(exact.force_uN - r1.force_uN).max() < 1e-8, label
    np.testing.assert_allclose(exact.pillar_displacement_um, r1.pillar_displacement_um, rtol=0, atol=1e-8)
    # first order: the change agrees with the run's to a few per cent of it (the second-order
    # term of a 0.1–1 % step)
    err = float(np.abs((first.positions_um - r0.positions_um) - d_run).max())
    assert err < 0.03 * scale, f"{label}: first-order change off by {err / scale:.2g} of the change"
    return r0


@pytest.mark.parametrize("label,effects0,effects1", _effect_cases() + FIELD_CASES, ids=lambda x: x if isinstance(x, str) else "")
def test_sensitivities_match_runs_for_every_library_effect(strip, label, effects0, effects1):
    p0 = ModelParams(twitch=TWITCH, max_dt_s=0.01, effects=effects0)
    p1 = p0.replace(effects=effects1)
    _check(strip, p0, p1, label)


@pytest.mark.parametrize("label,kw0,kw1", BASE_CASES, ids=[c[0] for c in BASE_CASES])
def test_sensitivities_match_runs_for_base_parameters(strip, label, kw0, kw1):
    p0 = ModelParams(**{"twitch": TWITCH, "max_dt_s": 0.01, **kw0})
    _check(strip, p0, p0.replace(**kw1), label)


def test_several_variants_at_once_and_dashpots(strip, monkeypatch):
    """All variants share one pass (here split over two threads); with Kelvin–Voigt dashpots (a
    non-symmetric tangent) too."""
    from napari_eht_vp.core.model import integrate

    monkeypatch.setattr(integrate, "_tangent_threads", lambda: 2)
    monkeypatch.setattr(integrate, "_MIN_VARIANTS_PER_THREAD", 1)
    p0 = ModelParams(twitch=TWITCH, max_dt_s=0.01, effects={"element_viscosity": {"eta_kPa_s": 0.3},
                                                              "strain_stiffening": {"beta": 3.0}})
    variants = [p0.replace(E_kPa=p0.E_kPa * 1.01),
                p0.replace(effects={"element_viscosity": {"eta_kPa_s": 0.303}, "strain_stiffening": {"beta": 3.0}}),
                p0.replace(effects={"element_viscosity": {"eta_kPa_s": 0.3}, "strain_stiffening": {"beta": 3.03}}),
                p0.replace(integrator="explicit", dt_s=1e-4)]  # not an implicit run: no sensitivities
    states: dict = {}
    simulate(strip, p0, T_S, element_forces=False, _states=states)
    out = linearised_runs(strip, states, variants)
    assert out[3] is None
    for v, r in zip(variants[:3], out[:3]):
        run = simulate(strip, v, T_S, element_forces=False)
        assert np.abs(r.positions_um - run.positions_um).max() < 1e-8


def test_fit_model_gives_jacobian_points_equal_to_its_runs(strip):
    """NetworkModel.predict_linearised (what the fit's Jacobian uses): the stepped points'
    predictions equal the model's own runs at them, from one pass along the run at the centre."""
    from napari_eht_vp.core.fit.forward import NetworkModel

    model = NetworkModel(strip, T_S)
    v = {"peak_kPa": 2.0, "onset_s": 0.1, "rate_hz": 1.5, "E_kPa": 12.0, "gamma_uN_s_per_um": 1e-3,
         "contractility_field.m3x3_1_1": 1.3, "transverse_expansion.centre_ratio": 0.0,
         "transverse_expansion.edge_ratio": 0.0}
    steps = {"E_kPa": 12.12, "peak_kPa": 2.02, "onset_s": 0.101, "contractility_field.m3x3_1_1": 1.4,
             "transverse_expansion.centre_ratio": 0.05}  # the last: from the effect's null
    variants = [{**v, k: x} for k, x in steps.items()]
    n0 = model.n_simulations
    near = model.predict_linearised(v, variants)
    assert model.n_simulations == n0 + 1  # the centre only
    centre = model(v)
    for var, p in zip(variants, near):
        assert np.abs(p.disp_um - centre.disp_um).max() > 1e-6  # each step moves the prediction
        run = model._simulate(var)
        assert np.abs(p.disp_um - run.disp_um).max() < 1e-8
        assert np.abs(p.deflection_um - run.deflection_um).max() < 1e-8
        assert np.abs(p.force_uN - run.force_uN).max() < 1e-8


def test_a_variant_does_not_depend_on_the_variants_beside_it(strip, monkeypatch):
    """Every stepped point stops its Newton iterations at its own test (as its run would), so
    its result is the same, bit for bit, alone, next to slowly converging variants, and however
    the variants are split between threads (a fit's result does not depend on the machine's
    core count or on what else shares the pass)."""
    from napari_eht_vp.core.model import integrate

    p0 = ModelParams(twitch=TWITCH, max_dt_s=0.01, effects={"strain_stiffening": {"beta": 3.0}})
    small = p0.replace(E_kPa=p0.E_kPa * 1.0001)
    others = [p0.replace(E_kPa=p0.E_kPa * 1.05),  # a large step: more iterations per step
              p0.replace(effects={"strain_stiffening": {"beta": 3.3}}),
              p0.replace(gamma_uN_s_per_um=p0.gamma_uN_s_per_um * 1.05)]
    states: dict = {}
    simulate(strip, p0, T_S, element_forces=False, _states=states)
    alone = linearised_runs(strip, states, [small])[0]
    monkeypatch.setattr(integrate, "_tangent_threads", lambda: 2)
    monkeypatch.setattr(integrate, "_MIN_VARIANTS_PER_THREAD", 1)
    together = linearised_runs(strip, states, others + [small])
    split = linearised_runs(strip, states, [others[0], small, others[1], others[2]])
    assert alone is not None and all(r is not None for r in together + split)
    np.testing.assert_array_equal(together[3].positions_um, alone.positions_um)
    np.testing.assert_array_equal(split[1].positions_um, alone.positions_um)
    np.testing.assert_array_equal(split[0].positions_um, together[0].positions_um)
    run = simulate(strip, small, T_S, element_forces=False)
    assert np.abs(alone.positions_um - run.positions_um).max() < 1e-8
