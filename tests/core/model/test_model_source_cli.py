"""NetworkSource (model-driven synthetic videos), the network constructors, params I/O and the CLI."""

import argparse
import json

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.model import ModelParams, Network, NetworkSource, simulate
from napari_eht_vp.core.rundir import read_run
from napari_eht_vp.core.synthetic import SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch, TraceTwitch

FAST = HillTwitch(onset_s=0.01, peak_kPa=2.0)


@pytest.fixture(scope="module")
def synth():
    return SyntheticParams(shape_yx=(96, 240), n_frames=14, fps=100.0, pixel_size_um=4.0, seed=3)


@pytest.fixture(scope="module")
def source(synth):
    mp = ModelParams(twitch=FAST, pillar_k_uN_per_um=0.5,
                     effects={"rigid_drift": {"drift_x_um_s": 40.0}, "pillar_asymmetry": {"stiffness_ratio_right_left": 1.5}})
    return NetworkSource(synth, mp, rows=4, cols=12)


def test_network_source_renders_and_truth_matches_simulation(synth, source):
    rec = generate(synth, source)
    assert rec.frames.shape == (14, 96, 240)
    sim = source.sim_result
    px = synth.pixel_size_um
    # node trajectories of the recording's ground truth = the simulated nodes (drift included)
    pos = rec.truth.positions_px(source.node_rest_px)
    assert np.abs(pos - sim.positions_um / px).max() < 1e-9
    assert np.abs(sim.displacement_um).max() / px > 1.0  # visible motion (> 1 px)
    # pillar tops move with the pillar nodes, drift goes to the global shift
    assert np.abs(rec.truth.pillar_deflection_px - sim.mechanical_pillar_displacement_um / px).max() < 1e-12
    assert np.allclose(rec.truth.global_shift_px[:, 1], 40.0 / px * synth.time_s)
    f = rec.truth.force_uN(sim.stiffness_left_uN_per_um, sim.stiffness_right_uN_per_um)
    tr = source.truth
    assert np.allclose(tr["node_positions_px"], sim.positions_um / px) and np.allclose(tr["force_left_uN"], f.force_left_uN)
    assert np.allclose(f.force_left_uN, sim.mechanical_force_left_uN, atol=1e-9)
    # the rendered tissue moves: frames differ inside the tissue
    mask = synth.tissue_mask()
    k = int(np.argmax(sim.force_uN))
    assert np.abs(rec.frames[k].astype(float) - rec.frames[0].astype(float))[mask].mean() > 0
    desc = json.loads(json.dumps(rec.truth.describe()))
    src = desc["source"]
    assert src["name"] == "NetworkSource" and src["effects"]["pillar_asymmetry"]["stiffness_ratio_right_left"] == 1.5
    assert ModelParams.from_dict(src["model"]) == source.model_params


def test_network_source_field_is_continuous_and_anchored(synth, source):
    k = min(int(np.argmax(source.sim_result.force_uN)), synth.n_frames - 2)
    t = synth.time_s[k]
    # exact at the nodes (mechanical displacement, drift excluded)
    dy, dx = source.displacement_px(source.node_rest_px[:, 0], source.node_rest_px[:, 1], t)
    mech = source.sim_result.mechanical_displacement_um[k] / synth.pixel_size_um
    assert np.allclose(np.column_stack([dy, dx]), mech, atol=1e-9)
    # at the pillar edge on the axis the tissue moves with the pillar top
    a = synth.axis_yx
    for side, sign in ((0, -1), (1, 1)):
        c = np.asarray([synth.pillar_left_yx, synth.pillar_right_yx][side])
        edge = c - sign * synth.pillar_radius_px * a
        uy, ux = source.displacement_px(edge[0], edge[1], t)
        assert np.allclose([uy, ux], source.pillar_displacement_px(t)[side], atol=1e-9)
    # between frames: linear in time
    t_mid = 0.5 * (synth.time_s[k] + synth.time_s[k + 1])
    m = source.displacement_px(source.node_rest_px[:, 0], source.node_rest_px[:, 1], t_mid)
    n1 = source.displacement_px(source.node_rest_px[:, 0], source.node_rest_px[:, 1], synth.time_s[k + 1])
    assert np.allclose(m[1], 0.5 * (dx + n1[1]))
    # smooth along a line through the tissue: no jumps between neighbouring samples
    s = np.linspace(-0.5 * synth.pillar_gap_px, 0.5 * synth.pillar_gap_px, 2001)
    y = synth.centre_yx[0] + s * a[0] + 5.0
    x = synth.centre_yx[1] + s * a[1]
    _, ux = source.displacement_px(y, x, t)
    assert np.abs(np.diff(ux)).max() < 0.05


def test_network_from_tracks_round_trip(strip):
    r = simulate(strip, ModelParams(), np.arange(20) / 100.0)
    tr = r.to_tracks(pixel_size_um=2.5)
    assert tr.positions_px.shape == (20, strip.n_nodes, 2) and tr.fps == pytest.approx(100.0)
    assert np.allclose(tr.positions_px[0] * 2.5, strip.positions_um)
    net = Network.from_tracks(tr, r.pillars_px(2.5))
    assert np.allclose(net.positions_um, strip.positions_um)
    assert np.array_equal(net.element_i, strip.element_i) and np.array_equal(net.element_j, strip.element_j)
    assert np.allclose(net.width_um, strip.width_um) and np.allclose(net.rest_length_um, strip.rest_length_um)
    with pytest.raises(InputError, match="pillar"):
        Network.from_tracks(tr, {"left": [[1, 2]]})
    data, features = tr.to_napari()
    assert data.shape == (20 * strip.n_nodes, 4)


def test_tissue_widths_and_rotation():
    """Row shares add up to the strip width; a rotated copy simulates identically."""
    net = Network.rectangular(4, 8, 400.0, 120.0)
    h = net.element_kind == 0
    assert np.allclose(net.width_um[h], 30.0)
    th = np.deg2rad(27.0)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    rot = Network.from_grid(net.positions_um @ R.T, net.row, net.col, pillar_left_um=R @ net.pillar_left_um,
                            pillar_right_um=R @ net.pillar_right_um)
    t = np.arange(40) / 100.0
    a, b = simulate(net, ModelParams(), t), simulate(rot, ModelParams(), t)
    assert np.allclose(a.force_uN, b.force_uN, rtol=1e-7, atol=1e-9)
    pa, qa = a.split(a.displacement_um)
    pb, qb = b.split(b.displacement_um)
    assert np.abs(pa - pb).max() < 1e-7 and np.abs(qa - qb).max() < 1e-7


def test_params_round_trip_and_trace_twitch():
    tt = TraceTwitch(time_s=[0.0, 0.1, 0.2, 0.5], tension_kPa_values=[0.0, 1.5, 0.7, 0.0])
    p = ModelParams(E_kPa=12.0, twitch=tt, activation_scale_rows=[0.8, 0.9],
                    effects={"anisotropy": {"transverse_ratio": 0.5}})
    d = json.loads(json.dumps(p.to_dict()))
    q = ModelParams.from_dict(d)
    assert isinstance(q.twitch, TraceTwitch) and q == p
    r = simulate(Network.rectangular(2, 5, 200.0, 60.0), q, np.arange(60) / 100.0)
    assert r.element_active_force_uN.max() > 0 and r.force_uN[-1] < 0.05 * r.force_uN.max()
    with pytest.raises(InputError, match="unknown parameter"):
        ModelParams.from_dict({"E": 3})
    with pytest.raises(InputError, match="integrator"):
        ModelParams(integrator="rk4")


def test_scipy_and_numba_backends_agree(strip):
    p = ModelParams(effects={"element_viscosity": {"eta_kPa_s": 0.5}, "strain_stiffening": {"beta": 5.0}})
    t = np.arange(40) / 100.0
    a, b = simulate(strip, p, t, backend="scipy"), simulate(strip, p, t)
    assert np.abs(a.positions_um - b.positions_um).max() < 1e-8
    ea = simulate(strip, p.replace(integrator="explicit"), t[:15], backend="scipy")
    eb = simulate(strip, p.replace(integrator="explicit"), t[:15])
    assert np.abs(ea.positions_um - eb.positions_um).max() < 1e-8


def _cli(argv):
    from napari_eht_vp.cli import simulate as cli_sim

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command")
    cli_sim.register(sub)
    args = parser.parse_args(["simulate", *argv])
    return args.func(args)


def test_cli_rectangular_and_session(tmp_path):
    params = {"E_kPa": 9.0, "effects": {"pillar_asymmetry": {"stiffness_ratio_right_left": 2.0}}}
    (tmp_path / "p.json").write_text(json.dumps(params))
    out = tmp_path / "rect"
    assert _cli(["--rows", "3", "--cols", "8", "--length-um", "400", "--width-um", "100", "--params",
                 str(tmp_path / "p.json"), "--fps", "50", "--duration-s", "0.6", "--pixel-size", "2", "--out", str(out)]) == 0
    run = read_run(out)
    s = run.summary
    assert s["command"] == "simulate" and s["fps"] == 50 and s["pixel_size_um"] == 2
    assert s["model"]["E_kPa"] == 9.0 and s["pillar_stiffness_uN_per_um"] == [1.0, 2.0]
    assert run.tracks.positions_px.shape == (30, 24, 2)
    assert run.force.force_uN.max() > 0
    # the written run reproduces a direct simulation of the network rebuilt from it
    net = Network.from_tracks(run.tracks, s["pillars"])
    direct = simulate(net, ModelParams.from_dict(s["model"]), np.arange(30) / 50.0)
    assert np.allclose(direct.force_uN, run.force.force_uN, atol=2e-6)
    # a session (plain JSON dict) with edited particles
    pos = run.tracks.positions_px[0]
    keep = np.arange(pos.shape[0]) != 5
    sess = {"fps": 50.0, "pixel_size_um": 2.0,
            "particles": {"positions_px": pos[keep].tolist(), "track_id": run.tracks.track_id[keep].tolist(),
                          "row": run.tracks.row[keep].tolist(), "col": run.tracks.col[keep].tolist()},
            "pillars": {**s["pillars"], "stiffness_uN_per_um": 1.7}, "model": {"gamma_uN_s_per_um": 0.02}}
    (tmp_path / "s.json").write_text(json.dumps(sess))
    out2 = tmp_path / "sess"
    assert _cli(["--session", str(tmp_path / "s.json"), "--duration-s", "0.4", "--out", str(out2)]) == 0
    run2 = read_run(out2)
    assert run2.tracks.n_tracks == 23 and run2.summary["model"]["pillar_k_uN_per_um"] == 1.7
    assert run2.summary["model"]["gamma_uN_s_per_um"] == 0.02
    with pytest.raises(InputError, match="either --session"):
        _cli(["--session", str(tmp_path / "s.json"), "--rows", "3", "--out", str(out2)])
    with pytest.raises(InputError, match="give --session"):
        _cli(["--rows", "3", "--out", str(out2)])


def test_cli_session_with_roi_and_grid(tmp_path):
    """A session without edited particles: the VP grid is built from its ROI and grid settings."""
    sess = {"fps": 50.0, "pixel_size_um": 2.0, "roi": [[40, 40], [40, 460], [110, 460], [110, 40]],
            "grid": {"rows": 4, "cols": 12},
            "pillars": {"left": [[75, 20]], "right": [[75, 480]], "stiffness_uN_per_um": 2.0}}
    (tmp_path / "s.json").write_text(json.dumps(sess))
    assert _cli(["--session", str(tmp_path / "s.json"), "--duration-s", "0.3", "--out", str(tmp_path / "o")]) == 0
    run = read_run(tmp_path / "o")
    assert run.tracks.n_tracks == 48 and sorted(set(run.tracks.row)) == [0, 1, 2, 3]
    assert run.summary["pillar_stiffness_uN_per_um"] == [2.0, 2.0]
    assert run.summary["pillars"]["left"] == [[75.0, 20.0]]
    assert run.force.force_uN.max() > 0
    with pytest.raises(InputError, match="pillar points"):
        (tmp_path / "bad.json").write_text(json.dumps({**sess, "pillars": {}}))
        _cli(["--session", str(tmp_path / "bad.json"), "--out", str(tmp_path / "o2")])


def test_subsampled_grid_stays_connected():
    """Keeping every other column (as the fitter's grid subsampling does) must not break the
    chains: neighbours are the next existing column; a single deleted node stays a hole."""
    full = Network.rectangular(3, 9, 400.0, 90.0)
    keep = full.col % 2 == 0
    sub = Network.from_grid(full.positions_um[keep], full.row[keep], full.col[keep],
                            pillar_left_um=full.pillar_left_um, pillar_right_um=full.pillar_right_um)
    compact = Network.from_grid(full.positions_um[keep], full.row[keep], full.col[keep] // 2,
                                pillar_left_um=full.pillar_left_um, pillar_right_um=full.pillar_right_um)
    assert np.sum(sub.element_kind == 0) == 3 * 4
    assert sub.n_elements == compact.n_elements
    assert np.allclose(np.sort(sub.rest_length_um), np.sort(compact.rest_length_um))
    assert np.allclose(np.sort(sub.width_um), np.sort(compact.width_um))
    t = np.arange(30) / 100.0
    a, b = simulate(sub, ModelParams(), t), simulate(compact, ModelParams(), t)
    assert np.allclose(a.force_uN, b.force_uN, rtol=1e-9, atol=1e-12)
    assert set(sub.col) == {0, 2, 4, 6, 8}  # original indices are kept for the output
