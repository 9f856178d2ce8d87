"""Analytic and symmetry checks of the network integrators."""

import warnings

import numpy as np
import pytest
from model_helpers import ConstantTension

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.model import (
    CONNECTOR, HORIZONTAL, ModelParams, Network, StabilityWarning, simulate, stable_dt_explicit,
)
from napari_eht_vp.core.twitch import HillTwitch


def single_row(n=6, spacing=40.0, gap_left=30.0, gap_right=50.0, width=60.0):
    x = np.arange(n) * spacing
    pos = np.column_stack([np.full(n, 100.0), x])
    return Network.from_grid(
        pos, np.zeros(n, int), np.arange(n), pillar_left_um=(100.0, -gap_left),
        pillar_right_um=(100.0, x[-1] + gap_right), row_width_um=width,
    )


def test_single_row_reaches_analytic_equilibrium():
    """Series springs + pillars under constant active tension T:
    F = (n−1)·f_a/k_h / (1/k_L + 1/k_R + (n−1)/k_h + 1/k_cL + 1/k_cR), δ = F/k."""
    n, s, gl, gr, w = 6, 40.0, 30.0, 50.0, 60.0
    net = single_row(n, s, gl, gr, w)
    E, th, T0, kL, kR = 8.0, 80.0, 1.7, 0.6, 1.3
    p = ModelParams(E_kPa=E, thickness_um=th, gamma_uN_s_per_um=2e-4, pillar_k_uN_per_um=kL,
                    pillar_k_right_uN_per_um=kR, twitch=ConstantTension(T0))
    r = simulate(net, p, np.linspace(0, 3.0, 31))
    A = th * w
    fa = T0 * 1e-3 * A
    kh = E * 1e-3 * A / s
    kcl, kcr = E * 1e-3 * A / gl, E * 1e-3 * A / gr
    F = (n - 1) * fa / kh / (1 / kL + 1 / kR + (n - 1) / kh + 1 / kcl + 1 / kcr)
    assert r.deflection_left_um[-1] == pytest.approx(F / kL, rel=1e-6)
    assert r.deflection_right_um[-1] == pytest.approx(F / kR, rel=1e-6)
    assert r.force_left_uN[-1] == pytest.approx(F, rel=1e-6)
    assert r.force_right_uN[-1] == pytest.approx(F, rel=1e-6)
    # every element of the chain carries the same total tension F (force balance)
    tot = r.element_active_force_uN[-1] + r.element_passive_force_uN[-1]
    assert np.allclose(tot, F, rtol=1e-6)
    # the chain stays straight
    assert np.max(np.abs(r.displacement_um[-1][:, 0])) < 1e-9


def test_force_balance_2d_at_equilibrium(strip):
    """Sum of connector tensions projected on the axis = pillar force (each end)."""
    p = ModelParams(gamma_uN_s_per_um=1e-3, twitch=ConstantTension(1.2), activation_scale_rows=[0.8, 0.9])
    r = simulate(strip, p, np.linspace(0, 2.0, 21))
    net = strip
    allpos0 = net.all_positions_um
    U = np.vstack([r.positions_um[-1], net.pillar_left_um + r.pillar_displacement_um[-1, 0],
                   net.pillar_right_um + r.pillar_displacement_um[-1, 1]])
    assert np.allclose(U[:-2] - allpos0[:-2], r.displacement_um[-1])
    conn = net.element_kind == CONNECTOR
    f = (r.element_passive_force_uN[-1] + r.element_active_force_uN[-1])[conn]
    i, j = net.element_i[conn], net.element_j[conn]
    u = U[j] - U[i]
    u /= np.linalg.norm(u, axis=1)[:, None]
    left = j == net.n_nodes
    # pillar nodes are pulled along −u (towards the tissue); project on the inward direction
    pull_left = -(f[left][:, None] * u[left]) @ net.axis_yx
    pull_right = (f[~left][:, None] * u[~left]) @ net.axis_yx
    assert pull_left.sum() == pytest.approx(r.force_left_uN[-1], rel=1e-7)
    assert pull_right.sum() == pytest.approx(r.force_right_uN[-1], rel=1e-7)
    # both pillars carry the same force in a static equilibrium
    assert r.force_left_uN[-1] == pytest.approx(r.force_right_uN[-1], rel=1e-7)


def test_uniform_tension_is_mirror_symmetric(strip):
    """Figure 4 (uniform): perpendicular motion mirror-symmetric about the centre line."""
    t = np.arange(100) / 100.0
    r = simulate(strip, ModelParams(), t)
    par, perp = r.split(r.displacement_um)
    P = perp.reshape(t.size, 5, 20)
    A = par.reshape(t.size, 5, 20)
    assert np.max(np.abs(P)) > 0.5  # there is perpendicular motion
    assert np.max(np.abs(P + P[:, ::-1])) < 1e-9
    assert np.max(np.abs(A - A[:, ::-1])) < 1e-9
    assert np.max(np.abs(P[:, 2])) < 1e-9  # centre row stays on the centre line
    # end columns are pulled towards the pillar (centre line): top row moves +perp, bottom −perp
    k = int(np.argmax(r.force_uN))
    assert P[k, 0, 0] > 0.1 and P[k, 4, 0] < -0.1


def test_row_activation_80_90_bends_towards_weak_side(strip):
    """Figure 4 (80 % top row, 90 % second row): the stronger bottom rows shorten more, the strip
    bends with the bottom on the concave side, so its middle bows towards the weak (top) side,
    i.e. along −perp; the motion is no longer mirror-symmetric."""
    t = np.arange(100) / 100.0
    r = simulate(strip, ModelParams(activation_scale_rows=[0.8, 0.9]), t)
    par, perp = r.split(r.displacement_um)
    k = int(np.argmax(r.force_uN))
    P = perp[k].reshape(5, 20)
    mid = P[:, 5:15]
    assert mid.mean() < -0.3  # the middle moves towards the top (weaker) rows
    assert P[2, 5:15].max() < 0  # the centre row leaves the centre line towards the top
    asym = np.abs(P + P[::-1]).max()
    assert asym > 0.1
    # weaker activation gives less force than uniform activation
    r0 = simulate(strip, ModelParams(), t)
    assert r.force_uN.max() < r0.force_uN.max()


def test_explicit_refuses_and_warns_above_stable_dt(strip):
    p = ModelParams(integrator="explicit")
    t = np.arange(30) / 100.0
    dtc = stable_dt_explicit(strip, p, t)
    assert 0 < dtc < 0.1
    # output interval = internal step, so the requested step is the one taken
    with pytest.raises(InputError, match="stable limit"):
        simulate(strip, p.replace(dt_s=1.05 * dtc), np.arange(30) * 1.05 * dtc)
    with pytest.warns(StabilityWarning):
        r = simulate(strip, p.replace(dt_s=0.9 * dtc), np.arange(30) * 0.9 * dtc)
    assert np.all(np.isfinite(r.positions_um))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        simulate(strip, p.replace(dt_s=0.5 * dtc), t)


def test_stable_dt_matches_2_gamma_over_lambda_max(strip):
    p = ModelParams(gamma_uN_s_per_um=0.02, gamma_pillar_uN_s_per_um=0.02)
    from napari_eht_vp.core.model.effects import make_setup
    from napari_eht_vp.core.model.forces import Mechanics

    K = Mechanics(strip, p, make_setup(strip, p)).stiffness_matrix().toarray()
    lam = np.linalg.eigvalsh(K).max()
    assert stable_dt_explicit(strip, p) == pytest.approx(2 * 0.02 / lam, rel=1e-9)


def _twitch_run(net, **kw):
    t = np.arange(41) / 100.0
    p = ModelParams(twitch=HillTwitch(onset_s=0.02), **kw)
    return simulate(net, p, t)


def test_explicit_and_implicit_agree_where_stable(strip):
    ref = _twitch_run(strip, implicit_order=2, dt_s=2.5e-4)
    dtc = stable_dt_explicit(strip, ModelParams(twitch=HillTwitch(onset_s=0.02)), np.arange(41) / 100.0)
    ex = _twitch_run(strip, integrator="explicit", dt_s=0.4 * dtc)
    scale = np.abs(ref.displacement_um).max()
    assert np.abs(ex.displacement_um - ref.displacement_um).max() < 0.01 * scale
    assert np.abs(ex.force_uN - ref.force_uN).max() < 0.01 * ref.force_uN.max()


def test_time_step_convergence_orders(strip):
    """Forward and backward Euler converge to first order, BDF2 to second order in Δt."""
    ref = _twitch_run(strip, dt_s=1.25e-4)
    dtc = stable_dt_explicit(strip, ModelParams(twitch=HillTwitch(onset_s=0.02)), np.arange(41) / 100.0)
    # steps that divide the 10 ms output interval exactly
    h0 = {"explicit": 0.01 / np.ceil(0.01 / (0.4 * dtc)), 1: 0.005, 2: 0.005}

    def err(kind, h):
        kw = {"integrator": "explicit"} if kind == "explicit" else {"implicit_order": kind}
        r = _twitch_run(strip, dt_s=h, **kw)
        return np.abs(r.displacement_um - ref.displacement_um).max()

    for kind, order in (("explicit", 1), (1, 1), (2, 2)):
        h = h0[kind]
        ratio = err(kind, h) / err(kind, h / 2)
        assert ratio == pytest.approx(2.0**order, rel=0.25), (kind, ratio)


def test_elements_and_holes():
    net = Network.rectangular(3, 5, 200.0, 60.0)
    assert np.sum(net.element_kind == HORIZONTAL) == 3 * 4
    keep = np.ones(15, bool)
    keep[7] = False  # delete the centre particle (row 1, col 2)
    holed = Network.from_grid(net.positions_um[keep], net.row[keep], net.col[keep],
                              pillar_left_um=net.pillar_left_um, pillar_right_um=net.pillar_right_um)
    # the centre node had 2 horizontal, 2 vertical and 4 diagonal elements
    assert holed.n_elements == net.n_elements - 8
    r = simulate(holed, ModelParams(), np.arange(30) / 100.0)
    assert np.all(np.isfinite(r.positions_um)) and r.force_uN.max() > 0


def test_implicit_is_stable_far_above_the_explicit_limit():
    """Stiff case (tiny drag): 10 ms steps are ~10⁴ × the explicit limit, yet the implicit
    integrator lands on the analytic equilibrium of the single row."""
    n, s, gl, gr, w = 6, 40.0, 30.0, 50.0, 60.0
    net = single_row(n, s, gl, gr, w)
    p = ModelParams(E_kPa=8.0, thickness_um=80.0, gamma_uN_s_per_um=1e-6, pillar_k_uN_per_um=0.6,
                    pillar_k_right_uN_per_um=1.3, twitch=ConstantTension(1.7), dt_s=0.01)
    t = np.linspace(0, 0.2, 21)
    assert stable_dt_explicit(net, p) < 1e-4 * 0.01
    r = simulate(net, p, t)
    A = 80.0 * w
    kh, fa = 8.0e-3 * A / s, 1.7e-3 * A
    F = (n - 1) * fa / kh / (1 / 0.6 + 1 / 1.3 + (n - 1) / kh + (gl + gr) / (8e-3 * A))
    assert r.force_left_uN[-1] == pytest.approx(F, rel=1e-6)
    with pytest.raises(InputError, match="stable limit"):
        simulate(net, p.replace(integrator="explicit"), t)


def test_collapsing_network_raises_a_clear_error(strip):
    from napari_eht_vp.core.model import SimulationError

    p = ModelParams(E_kPa=0.2, twitch=ConstantTension(1.5))
    with pytest.raises(SimulationError, match="increase E_kPa") as info:
        simulate(strip, p, np.linspace(0, 0.5, 6))
    assert isinstance(info.value, FloatingPointError)  # fitters treat it as an invalid trial point


@pytest.mark.parametrize("order", [1, 2])
def test_error_control_meets_rtol(strip, order):
    t = np.arange(41) / 100.0
    ref = _twitch_run(strip, dt_s=1.25e-4)
    r = _twitch_run(strip, rtol=1e-3, implicit_order=order)
    err = np.abs(r.displacement_um - ref.displacement_um).max() / np.abs(ref.displacement_um).max()
    assert err < 1e-3
    assert r.info["error_estimate_um"] <= 1e-3 * np.abs(r.displacement_um).max()
    assert r.params.rtol == 1e-3 and r.time_s.size == t.size


def test_kernel_hands_over_to_scipy_stepper_mid_run(strip, monkeypatch):
    """When the compiled kernel stops (non-positive pivot / Newton failure) at some step, the scipy
    stepper continues from the kernel's state and history; the result is unchanged."""
    from napari_eht_vp.core.model import integrate

    t = np.arange(41) / 100.0
    ref = simulate(strip, ModelParams(), t)
    real = integrate.implicit_run

    def stops_at_50(steps, *args):
        args = list(args)
        rc = real(steps[:51], *args)  # run the first 50 steps only
        assert rc == -1
        return 50

    monkeypatch.setattr(integrate, "implicit_run", stops_at_50)
    r = simulate(strip, ModelParams(), t)
    assert r.info["fallback_at_step"] == 50
    assert np.abs(r.positions_um - ref.positions_um).max() < 1e-8


def test_fit_runs_skip_element_forces_and_repeat_from_the_memo(strip):
    """element_forces=False changes nothing but the (T, E) element forces; the fit's forward
    model gives a repeated parameter set (an effect at its null = no effect) from its memo."""
    from napari_eht_vp.core.fit.forward import NetworkModel

    t = np.arange(40) / 50.0
    p = ModelParams(twitch=HillTwitch(peak_kPa=2.0, rate_hz=1.0, onset_s=0.1),
                    effects={"regional_contractility": {"transverse_gradient": 0.2}})
    full, lean = simulate(strip, p, t), simulate(strip, p, t, element_forces=False)
    np.testing.assert_array_equal(full.positions_um, lean.positions_um)
    np.testing.assert_array_equal(full.force_uN, lean.force_uN)
    assert lean.element_passive_force_uN is None and full.element_passive_force_uN.shape == (t.size, strip.n_elements)
    model = NetworkModel(strip, t)
    v = {"peak_kPa": 2.0, "onset_s": 0.1, "rate_hz": 1.0, "E_kPa": 12.0}
    a = model(v)
    b = model({**v, "regional_contractility.transverse_gradient": 0.0})  # at its null
    c = model({**v, "E_kPa": 12.5})
    assert b is a and model.n_simulations == 2 and not a.disp_um.flags.writeable
    assert np.abs(c.disp_um - a.disp_um).max() > 1e-3  # a different model is simulated
    np.testing.assert_array_equal(model._simulate(v).disp_um, a.disp_um)  # the memo holds what a run gives
