"""Each effect changes the output in the direction the mechanics predicts and is smooth at its null."""

import numpy as np
import pytest
from model_helpers import ConstantTension
from scipy.optimize import brentq

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.model import EFFECTS, HORIZONTAL, ModelParams, Network, simulate
from napari_eht_vp.core.twitch import HillTwitch, TraceTwitch

T = np.arange(60) / 100.0  # one beat (onset 0.1 s, peak ≈ 0.23 s)


@pytest.fixture(scope="module")
def small():
    return Network.rectangular(3, 10, 600.0, 150.0)


@pytest.fixture(scope="module")
def base(small):
    return simulate(small, ModelParams(), T)


def run(net, t=T, **effects):
    return simulate(net, ModelParams(effects=effects), t)


def peak(r):
    return int(np.argmax(r.force_uN))


def test_registry_names_and_validation():
    assert set(EFFECTS) == {"regional_contractility", "activation_delay", "strain_stiffening", "element_viscosity",
                            "pillar_asymmetry", "rigid_drift", "anisotropy", "end_stiffness", "active_ends",
                            "contractility_field", "activation_field", "anchor_stiffness", "anchor_activation",
                            "attachment_height", "transverse_expansion"}
    for spec in EFFECTS.values():
        assert spec.description
        for p in spec.parameters.values():
            assert p.lower <= p.null <= p.upper and p.unit and p.doc
    with pytest.raises(InputError, match="valid effects"):
        ModelParams(effects={"viscosity": {}})
    with pytest.raises(InputError, match="valid parameters"):
        ModelParams(effects={"element_viscosity": {"eta": 1.0}})
    with pytest.raises(InputError, match="outside"):
        ModelParams(effects={"pillar_asymmetry": {"stiffness_ratio_right_left": -1.0}})
    p = ModelParams(effects={"rigid_drift": {"drift_x_um_s": 3}})
    assert p.effects == {"rigid_drift": {"drift_y_um_s": 0.0, "drift_x_um_s": 3.0}}
    assert ModelParams.from_dict(p.to_dict()) == p


def test_null_values_reproduce_the_base_model(small, base):
    nulls = {name: spec.null_values for name, spec in EFFECTS.items()}
    r = run(small, **nulls)
    assert np.abs(r.positions_um - base.positions_um).max() < 1e-9
    assert np.abs(r.force_uN - base.force_uN).max() < 1e-9


STEPS = {
    ("regional_contractility", "transverse_gradient"): 1e-3,
    ("regional_contractility", "axial_gradient"): 1e-3,
    ("activation_delay", "slowness_ms_per_mm"): 0.05,
    ("strain_stiffening", "beta"): 0.2,
    ("element_viscosity", "eta_kPa_s"): 0.002,
    ("pillar_asymmetry", "stiffness_ratio_right_left"): 1e-3,
    ("rigid_drift", "drift_y_um_s"): 0.1,
    ("rigid_drift", "drift_x_um_s"): 0.1,
    ("anisotropy", "transverse_ratio"): 1e-3,
    ("end_stiffness", "connector_ratio"): 1e-3,
    ("active_ends", "connector_activation"): 1e-3,
}


@pytest.mark.parametrize("key", sorted(STEPS))
def test_smooth_at_null(small, base, key):
    """f(null ± h) − f(null) is linear in h (no jump or kink at the null value)."""
    name, param = key
    spec = EFFECTS[name].parameters[param]
    h = STEPS[key]

    def out(v):
        r = run(small, **{name: {param: v}})
        return np.concatenate([r.positions_um.ravel(), r.deflection_left_um, r.deflection_right_um])

    f0 = np.concatenate([base.positions_um.ravel(), base.deflection_left_um, base.deflection_right_um])
    if spec.null - h >= spec.lower:
        d_plus, d_minus = out(spec.null + h) - f0, f0 - out(spec.null - h)
    else:  # one-sided (null on the lower bound): compare successive forward differences
        f1 = out(spec.null + h)
        d_plus, d_minus = out(spec.null + 2 * h) - f1, f1 - f0
    size = np.abs(d_plus).max()
    assert size > 1e-6  # the parameter does something
    assert np.abs(d_plus - d_minus).max() < 0.05 * size


def test_transverse_gradient_bends_towards_weak_side(small):
    """g > 0: bottom rows stronger → middle bows towards the top (−perp); g < 0 mirrors it."""
    rp = run(small, regional_contractility={"transverse_gradient": 0.3})
    rm = run(small, regional_contractility={"transverse_gradient": -0.3})
    _, pp = rp.split(rp.displacement_um[peak(rp)])
    _, pm = rm.split(rm.displacement_um[peak(rm)])
    mid = (small.col >= 3) & (small.col <= 6)
    assert pp[mid].mean() < -0.05
    assert pm[mid].mean() == pytest.approx(-pp[mid].mean(), rel=1e-6)


def test_axial_gradient_shifts_tissue_towards_strong_side(small, base):
    """a > 0: right half stronger → it shortens more, the tissue middle moves right (+axis)."""
    r = run(small, regional_contractility={"axial_gradient": 0.3})
    par, _ = r.split(r.displacement_um[peak(r)])
    par0, _ = base.split(base.displacement_um[peak(base)])
    mid = small.col == 5
    assert abs(par0[small.col == 5].mean() + par0[small.col == 4].mean()) < 1e-9  # symmetric base
    assert par[mid].mean() - par0[mid].mean() > 0.1


def test_row_scale_extra_equals_activation_scale_rows(small):
    a = run(small, regional_contractility={"row_scale": [0.8, 0.9]})
    b = simulate(small, ModelParams(activation_scale_rows=[0.8, 0.9]), T)
    assert np.abs(a.positions_um - b.positions_um).max() < 1e-9


def _half_rise_time(t, y):
    """Time at which y first crosses half its maximum (linear interpolation)."""
    y = np.asarray(y)
    half = 0.5 * y.max()
    k = int(np.argmax(y >= half))
    return t[k - 1] + (half - y[k - 1]) / (y[k] - y[k - 1]) * (t[k] - t[k - 1])


def test_activation_delay_phase_lag_along_axis(small):
    """10 ms/mm over the 600 µm strip: activation of the right end 6 ms after the left end,
    centred on the tissue middle; the local shortening follows with the same sign of lag."""
    t = np.arange(0, 0.45, 0.001)
    r = run(small, t=t, activation_delay={"slowness_ms_per_mm": 10.0})
    h = np.flatnonzero(small.element_kind == HORIZONTAL)
    mid = small.element_midpoints_um()[h] @ small.axis_yx
    first, last = h[np.argmin(mid)], h[np.argmax(mid)]
    lag = _half_rise_time(t, r.element_active_force_uN[:, last]) - _half_rise_time(t, r.element_active_force_uN[:, first])
    expected = 10.0 * 1e-6 * (mid.max() - mid.min())
    assert lag == pytest.approx(expected, abs=2e-5)
    # element shortening (strain) of the first/last element of the middle row
    x0 = small.all_positions_um
    pos = np.concatenate([r.positions_um, small.pillar_left_um + r.pillar_displacement_um[:, :1],
                          small.pillar_right_um + r.pillar_displacement_um[:, 1:]], axis=1)
    i, j = small.element_i, small.element_j

    def shortening(e):
        L = np.linalg.norm(pos[:, j[e]] - pos[:, i[e]], axis=1)
        return 1 - L / np.linalg.norm(x0[j[e]] - x0[i[e]])

    row_mid = h[small.element_row[h] == 1]
    ml = small.element_midpoints_um()[row_mid] @ small.axis_yx
    lag_s = _half_rise_time(t, shortening(row_mid[np.argmax(ml)])) - _half_rise_time(t, shortening(row_mid[np.argmin(ml)]))
    assert 0.3 * expected < lag_s < 2.0 * expected
    # the reverse wave gives the mirrored lag
    r2 = run(small, t=t, activation_delay={"slowness_ms_per_mm": -10.0})
    lag2 = _half_rise_time(t, r2.element_active_force_uN[:, last]) - _half_rise_time(t, r2.element_active_force_uN[:, first])
    assert lag2 == pytest.approx(-expected, abs=2e-5)


def test_activation_delay_velocity_from_origin(small):
    t = np.arange(0, 0.3, 0.001)
    r = run(small, t=t, activation_delay={"velocity_cm_s": 5.0, "origin": "right"})
    h = np.flatnonzero(small.element_kind == HORIZONTAL)
    mid = small.element_midpoints_um()[h] @ small.axis_yx
    first, last = h[np.argmin(mid)], h[np.argmax(mid)]
    lag = _half_rise_time(t, r.element_active_force_uN[:, first]) - _half_rise_time(t, r.element_active_force_uN[:, last])
    assert lag == pytest.approx((mid.max() - mid.min()) / 5e4, abs=2e-5)
    with pytest.raises(InputError, match="either"):
        ModelParams(effects={"activation_delay": {"slowness_ms_per_mm": 1.0, "velocity_cm_s": 5.0}}).effects and run(
            small, activation_delay={"slowness_ms_per_mm": 1.0, "velocity_cm_s": 5.0})


def test_strain_stiffening_single_row_analytic():
    """Constant tension, one row: every element carries F; stretched connectors satisfy
    E·A·expm1(β ε_c)/β = F, compressed Hill springs f_a + E·A·expm1(β ε_h)/β = F, and the
    lengths add up to the pillar deflections."""
    n, s, gl, gr, w = 6, 40.0, 30.0, 50.0, 60.0
    pos = np.column_stack([np.full(n, 0.0), np.arange(n) * s])
    net = Network.from_grid(pos, np.zeros(n, int), np.arange(n), pillar_left_um=(0, -gl),
                            pillar_right_um=(0, (n - 1) * s + gr), row_width_um=w)
    E, th, T0, kL, kR, beta = 8.0, 80.0, 1.7, 0.6, 1.3, 20.0
    p = ModelParams(E_kPa=E, thickness_um=th, gamma_uN_s_per_um=2e-4, pillar_k_uN_per_um=kL,
                    pillar_k_right_uN_per_um=kR, twitch=ConstantTension(T0),
                    effects={"strain_stiffening": {"beta": beta}})
    r = simulate(net, p, np.linspace(0, 3.0, 31))
    EA = E * 1e-3 * th * w
    fa = T0 * 1e-3 * th * w

    def eps_of(f):
        return np.log1p(beta * f / EA) / beta

    def mismatch(F):
        return (n - 1) * s * eps_of(F - fa) + (gl + gr) * eps_of(F) + F / kL + F / kR

    F = brentq(mismatch, max(1e-9, fa - EA / beta * (1 - 1e-12)), fa * (1 - 1e-12))
    assert r.force_left_uN[-1] == pytest.approx(F, rel=1e-6)
    assert r.deflection_right_um[-1] == pytest.approx(F / kR, rel=1e-6)
    # stiffening shortens the stretched connectors and lengthens the shortening of compressed springs
    r0 = simulate(net, p.without_effect("strain_stiffening"), np.linspace(0, 3.0, 31))
    assert r.force_left_uN[-1] > r0.force_left_uN[-1]


def test_strain_stiffening_direction_in_strip(small, base):
    """In the strip the Hill springs are compressed (they soften) and the transverse elements are
    stretched (they stiffen): more force on the pillars; the stretched elements strain less per
    unit tension."""
    r = run(small, strain_stiffening={"beta": 20.0})
    assert r.force_uN.max() > base.force_uN.max()
    k = peak(r)
    stretched = r.element_passive_force_uN[k] > 0
    # tangent stiffness exp(β ε) > 1 for every stretched element
    x0 = small.all_positions_um
    pos = np.concatenate([r.positions_um[k], small.pillar_left_um[None] + r.pillar_displacement_um[k, :1],
                          small.pillar_right_um[None] + r.pillar_displacement_um[k, 1:]])
    L = np.linalg.norm(pos[small.element_j] - pos[small.element_i], axis=1)
    eps = L / small.rest_length_um - 1
    EA = 10.0 * 1e-3 * 100.0 * small.width_um
    lin = EA * eps
    assert np.all(r.element_passive_force_uN[k][stretched] > lin[stretched])


def _rt50(t, y):
    k = int(np.argmax(y))
    after = y[k:]
    j = int(np.argmax(after <= 0.5 * y[k]))
    return t[k + j] - t[k]


def test_element_viscosity_slows_relaxation(small, base):
    t = np.arange(0, 0.8, 0.002)
    r0 = run(small, t=t)
    r = run(small, t=t, element_viscosity={"eta_kPa_s": 2.0})
    assert _rt50(t, r.force_uN) > _rt50(t, r0.force_uN) + 0.004
    assert np.argmax(r.force_uN) > np.argmax(r0.force_uN)
    assert np.abs(r.element_viscous_force_uN).max() > 0
    # the dashpots resist shortening during the rise and lengthening during relaxation
    k_rise = int(np.argmax(np.gradient(r.force_uN)))
    h = small.element_kind == HORIZONTAL
    assert np.mean(r.element_viscous_force_uN[k_rise, h]) < 0


def test_pillar_asymmetry_stiffer_right_deflects_less(small, base):
    r = run(small, pillar_asymmetry={"stiffness_ratio_right_left": 2.0})
    k = peak(r)
    assert r.stiffness_right_uN_per_um == pytest.approx(2.0 * r.stiffness_left_uN_per_um)
    assert r.deflection_right_um[k] < r.deflection_left_um[k]
    # static equilibrium under constant tension: equal forces on both pillars, δ_R/δ_L = k_L/k_R
    st = simulate(small, ModelParams(gamma_uN_s_per_um=1e-3, twitch=ConstantTension(1.0),
                                     effects={"pillar_asymmetry": {"stiffness_ratio_right_left": 2.0}}),
                  np.linspace(0, 2, 11))
    assert st.deflection_right_um[-1] / st.deflection_left_um[-1] == pytest.approx(0.5, rel=1e-7)
    # the softer left pillar yields more, so the tissue as a whole shifts towards the right
    par, _ = r.split(r.displacement_um[k])
    par0, _ = base.split(base.displacement_um[peak(base)])
    assert abs(par0.mean()) < 1e-9 and par.mean() > 0.1


def test_rigid_drift_is_pure_translation(small, base):
    v = np.array([3.0, -5.0])
    r = run(small, rigid_drift={"drift_y_um_s": v[0], "drift_x_um_s": v[1]})
    shift = (T - T[0])[:, None] * v
    assert np.abs(r.positions_um - base.positions_um - shift[:, None, :]).max() < 1e-9
    assert np.abs(r.pillar_displacement_um - base.pillar_displacement_um - shift[:, None, :]).max() < 1e-9
    assert np.abs(r.mechanical_force_left_uN - base.force_left_uN).max() < 1e-9
    assert np.abs(r.deflection_left_um - base.deflection_left_um - shift @ small.axis_yx).max() < 1e-9
    assert np.abs(r.deflection_right_um - base.deflection_right_um + shift @ small.axis_yx).max() < 1e-9
    assert np.abs(r.mechanical_displacement_um - base.displacement_um).max() < 1e-9


def test_anisotropy_changes_transverse_motion(small, base):
    soft = run(small, anisotropy={"transverse_ratio": 0.3})
    stiff = run(small, anisotropy={"transverse_ratio": 3.0})

    def perp_max(r):
        return np.abs(r.split(r.displacement_um)[1]).max()

    assert perp_max(soft) > 1.2 * perp_max(base) > 1.2**2 * perp_max(stiff)
    # the axial force is carried by the horizontal chain: much less affected
    assert abs(soft.force_uN.max() / base.force_uN.max() - 1) < 0.5


def test_weak_region_reduces_local_shortening(small, base):
    """A Gaussian loss of activation around a point: the elements there shorten less."""
    h = np.flatnonzero(small.element_kind == HORIZONTAL)
    c = small.element_midpoints_um()[h[(small.element_row[h] == 1)][3]]
    r = run(small, regional_contractility={"weak_region": {"center_yx_um": c.tolist(), "sigma_um": 60.0, "depth": 0.8}})
    mid = small.element_midpoints_um()[h]
    near = h[np.argmin(np.linalg.norm(mid - c, axis=1))]
    far = h[np.argmax(np.linalg.norm(mid - c, axis=1))]
    k = peak(base)
    assert r.element_active_force_uN[k, near] == pytest.approx(0.2 * base.element_active_force_uN[k, near], rel=1e-9)
    assert r.element_active_force_uN[k, far] == pytest.approx(base.element_active_force_uN[k, far], rel=1e-3)
    # its passive spring is compressed less (it shortens less) than in the base model
    assert r.element_passive_force_uN[k, near] > base.element_passive_force_uN[k, near]


class PlainSource:
    """A tension source without delay support (core.twitch.TensionSource protocol only)."""

    def __init__(self):
        self.tw = HillTwitch()

    def tension_kPa(self, t_s):
        return self.tw.tension_kPa(t_s)


def test_delay_with_trace_and_plain_tension_sources(small):
    eff = {"activation_delay": {"slowness_ms_per_mm": 10.0}}
    a = simulate(small, ModelParams(effects=eff), T)
    b = simulate(small, ModelParams(twitch=PlainSource(), effects=eff), T)
    assert np.abs(a.positions_um - b.positions_um).max() < 1e-6
    tt = np.linspace(0, 1, 1001)
    tr = TraceTwitch(time_s=tt.tolist(), tension_kPa_values=HillTwitch().tension_kPa(tt).tolist())
    c = simulate(small, ModelParams(twitch=tr, effects=eff), T)
    assert np.abs(a.positions_um - c.positions_um).max() < 1e-3 * np.abs(a.displacement_um).max()


@pytest.mark.parametrize("name,h", [("E_kPa", 1e-3), ("gamma_uN_s_per_um", 1e-6), ("pillar_k_uN_per_um", 1e-3),
                                    ("peak_kPa", 1e-4), ("onset_s", 1e-5), ("decay_s", 1e-5)])
def test_smooth_in_base_parameters(small, base, name, h):
    """The fitter differentiates numerically in the base parameters too: central and one-sided
    differences agree (no hidden step-size or iteration-count jumps)."""

    def out(delta):
        p = ModelParams()
        if name in ("peak_kPa", "onset_s", "decay_s"):
            p = p.replace(twitch=p.twitch.replace(**{name: getattr(p.twitch, name) + delta}))
        else:
            p = p.replace(**{name: getattr(p, name) + delta})
        r = simulate(small, p, T)
        return np.concatenate([r.positions_um.ravel(), r.deflection_left_um])

    f0 = out(0.0)
    dp, dm = out(h) - f0, f0 - out(-h)
    assert np.abs(dp).max() > 1e-5
    assert np.abs(dp - dm).max() < 0.02 * np.abs(dp).max()


def test_stiffer_ends_stretch_less_and_pull_the_pillars_more(small, base):
    """connector_ratio > 1: the anchors stretch less, so at the same active tension the end
    particles stay closer to the pillars and the pillars deflect more (higher force)."""
    r = run(small, end_stiffness={"connector_ratio": 4.0})
    k0, k1 = peak(base), peak(r)
    left = small.col == 0

    def gap(res, k):  # axial stretch of the left anchors: end particles' motion − pillar's
        par, _ = res.split(res.displacement_um[k])
        return par[left].mean() - res.deflection_left_um[k]

    assert gap(r, k1) < 0.5 * gap(base, k0)
    assert r.force_uN[k1] > base.force_uN[k0] * 1.01
    soft = run(small, end_stiffness={"connector_ratio": 0.25})
    assert soft.force_uN[peak(soft)] < base.force_uN[k0]


def test_active_ends_shorten_the_anchors_and_raise_the_force(small, base):
    """connector_activation > 0: the anchors contract as well, so the end particles move less
    relative to the pillars (the gap shortens instead of stretching) and the force rises."""
    r = run(small, active_ends={"connector_activation": 1.0})
    k0, k1 = peak(base), peak(r)
    left = small.col == 0

    def gap(res, k):
        par, _ = res.split(res.displacement_um[k])
        return par[left].mean() - res.deflection_left_um[k]

    assert gap(base, k0) > 0  # passive anchors are stretched by the tension
    assert gap(r, k1) < gap(base, k0) - 0.05
    assert r.force_uN[k1] > base.force_uN[k0] * 1.01


def test_delayed_tension_equals_the_sum_over_beats_bit_for_bit():
    """The integrator's per-element Hill tension (which skips the times before each activation)
    is the plain sum of the twitch shape over the beats, to the last bit; NaNs of an extreme
    twitch (a^n underflows) are kept."""
    from napari_eht_vp.core.model.integrate import _hill_peak, _tension_kPa
    from napari_eht_vp.core.twitch import hill_shape

    def reference(tw, t, d):
        s = t[:, None] - d[None, :] if np.any(d != d[0]) else (t - d[0])[:, None]
        out = np.zeros(s.shape)
        for t0 in tw.activation_times(float(t.max())):
            out += hill_shape(s - t0, tw.rise_s, tw.rise_hill, tw.decay_s, tw.decay_hill)
        out = tw.peak_kPa * out / _hill_peak(tw.rise_s, tw.rise_hill, tw.decay_s, tw.decay_hill)
        return np.broadcast_to(out, (t.size, d.size))

    rng = np.random.default_rng(3)
    t = np.arange(400) * 0.005
    for k in range(12):
        tw = HillTwitch(peak_kPa=2.0, rate_hz=[0.0, 1.3, 2.5][k % 3], onset_s=rng.uniform(-0.3, 0.8),
                        rise_s=rng.uniform(0.02, 0.1), decay_s=rng.uniform(0.15, 0.4), decay_hill=rng.uniform(2, 7))
        d = rng.uniform(-0.2, 0.2, 40) if k % 2 else np.full(40, 0.05)
        assert _tension_kPa(tw, t, d).tobytes() == np.ascontiguousarray(reference(tw, t, d)).tobytes()
    tw = HillTwitch(rise_s=1e-4, rise_hill=100.0)
    d = rng.uniform(0.0, 0.1, 5)
    with np.errstate(invalid="ignore"):
        got, want = _tension_kPa(tw, t, d), reference(tw, t, d)
    assert np.isnan(want).any() and np.array_equal(got, want, equal_nan=True)


def test_validation_follows_a_replaced_effect_spec(monkeypatch):
    """Validation schemas are memoised per effect spec: a replaced spec's bounds apply at once."""
    import dataclasses

    from napari_eht_vp.core.model.effects import ParamSpec, validate_effects

    assert validate_effects({"anisotropy": {"transverse_ratio": 5.0}}) == {"anisotropy": {"transverse_ratio": 5.0}}
    narrow = dataclasses.replace(EFFECTS["anisotropy"], parameters={"transverse_ratio": ParamSpec(1.0, 0.5, 2.0)})
    monkeypatch.setitem(EFFECTS, "anisotropy", narrow)
    with pytest.raises(InputError, match="outside its range"):
        validate_effects({"anisotropy": {"transverse_ratio": 5.0}})
    with pytest.raises(InputError, match="unknown parameter"):
        validate_effects({"contractility_field": {"m3x5_0_0": 1.0, "m3x5_3_0": 1.0}})
