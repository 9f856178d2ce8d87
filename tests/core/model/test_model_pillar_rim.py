"""Connectors attach on the rims of rigid pillar tops of finite radius."""

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.model import ModelParams, Network, simulate
from napari_eht_vp.core.model.network import CONNECTOR
from napari_eht_vp.core.twitch import HillTwitch


def _grid(rows=3, cols=6, dx=50.0, dy=20.0):
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    pos = np.column_stack([(r.ravel() - (rows - 1) / 2) * dy, c.ravel() * dx])
    return pos, r.ravel(), c.ravel()


def test_rim_connectors_are_axial_and_span_the_gap():
    pos, r, c = _grid()
    R = 40.0
    pl, pr = np.array([0.0, -60.0]), np.array([0.0, 310.0])
    net = Network.from_grid(pos, r, c, pillar_left_um=pl, pillar_right_um=pr, pillar_radius_um=R)
    conn = net.element_kind == CONNECTOR
    d = net.rest_vector_um[conn]
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-12)  # parallel to the axis
    off = pos[net.element_i[conn], 0]
    gap_left = 60.0 - np.sqrt(R**2 - off**2)  # node at x = 0, rim at x = -60 + sqrt(R² - off²)
    left = net.element_j[conn] == net.n_nodes
    np.testing.assert_allclose(net.rest_length_um[conn][left], gap_left[left], rtol=1e-12)


def test_rim_single_row_equilibrium_matches_series_springs():
    # one row, constant tension: F = T·A·... with connectors of length = tissue gap only
    n = 6
    pos = np.column_stack([np.zeros(n), np.arange(n) * 40.0])
    R, gap = 30.0, 20.0
    pl = np.array([0.0, -gap - R])
    pr = np.array([0.0, pos[-1, 1] + gap + R])
    net = Network.from_grid(pos, np.zeros(n), np.arange(n), pillar_left_um=pl, pillar_right_um=pr,
                            row_width_um=50.0, pillar_radius_um=R)
    k = 2.0
    p = ModelParams(E_kPa=10.0, thickness_um=50.0, pillar_k_uN_per_um=k, gamma_uN_s_per_um=0.002,
                    twitch=HillTwitch(rate_hz=0, onset_s=0.0, peak_kPa=1.0, rise_s=1e-3, decay_s=1e3))
    t = np.linspace(0, 3.0, 31)
    res = simulate(net, p, t)
    EA = 10.0e-3 * 50.0 * 50.0  # µN
    TA = 1.0e-3 * 50.0 * 50.0
    L_h = 5 * 40.0
    # series: tissue (active) length change -δ_t: f = TA + EA·ε_h ; connectors passive: f = EA·ε_c
    # pillars: f = k·δ ; geometry: L_h·ε_h + 2·gap·ε_c + 2·δ = 0   (shortening balanced by pillars)
    # solve for f: ε_h = (f - TA)/EA, ε_c = f/EA
    f = TA * L_h / EA / (L_h / EA + 2 * gap / EA + 2 / k)
    assert res.force_left_uN[-1] == pytest.approx(f, rel=1e-4)
    assert res.force_right_uN[-1] == pytest.approx(f, rel=1e-4)


def test_rim_inside_particle_is_refused():
    pos, r, c = _grid()
    with pytest.raises(InputError, match="inside a pillar"):
        Network.from_grid(pos, r, c, pillar_left_um=(0.0, -30.0), pillar_right_um=(0.0, 300.0), pillar_radius_um=40.0)
