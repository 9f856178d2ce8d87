"""Model and Fit widgets on a run made from the synthetic ground truth (no tracking needed)."""

import numpy as np
import pytest

from napari_eht_vp._napari import _layers as L


@pytest.fixture(scope="module")
def truth_run():
    """A RunData whose tracks and force are the synthetic sample's ground truth."""
    from napari_eht_vp.core.particles import GridParams, make_grid
    from napari_eht_vp.core.rundir import RunData, make_summary
    from napari_eht_vp.core.synthetic import sample_recording
    from napari_eht_vp.core.tracks import Tracks

    rec = sample_recording()
    p = rec.params
    pil = p.pillar_points()
    grid = make_grid(p.roi_polygon(), (pil["left"][0], pil["right"][0]), GridParams(rows=3, cols=8),
                     shape_yx=p.shape_yx)
    pos = rec.truth.positions_px(grid.positions_px)
    tracks = Tracks(positions_px=pos, track_id=grid.track_id, row=grid.row, col=grid.col, fps=rec.fps,
                    pixel_size_um=rec.pixel_size_um, axis_yx=p.axis_yx, reference_frame=0)
    force = rec.truth.force_uN(2.0)
    summary = make_summary("track", fps=rec.fps, pixel_size_um=rec.pixel_size_um, axis_yx=p.axis_yx.tolist(),
                           reference_frame=0, pillars=pil, pillar_stiffness_uN_per_um=2.0)
    return rec, RunData(path=None, tracks=tracks, force=force, summary=summary)


@pytest.fixture
def viewer_run(make_napari_viewer, truth_run):
    from napari_eht_vp._napari.sample_data import sample_layers

    rec, run = truth_run
    viewer = make_napari_viewer()
    for data, kwargs, kind in sample_layers(rec):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    data, kwargs, _ = L.tracks_layer_data(run.tracks, extra_meta={"run": run})
    viewer.add_tracks(data, **kwargs)
    return viewer, run


def test_model_widget_simulates_in_worker_and_overlays_nodes(viewer_run, qtbot):
    from napari_eht_vp._napari.widgets.model import ModelWidget
    from napari_eht_vp.core.model import Network, simulate

    viewer, run = viewer_run
    w = ModelWidget(viewer)
    qtbot.addWidget(w)
    assert w.params().pillar_k_uN_per_um == pytest.approx(2.0)  # prefilled from the run
    w.runner.wait()  # the parameters were first estimated from the measurement
    w.form.widget("E_kPa").value = 7.5
    w.simulate()
    assert w.runner.wait() == "done", w.runner.status.text()
    layer = viewer.layers["model nodes"]
    assert L.role_of(layer) == "model"
    T, N = run.tracks.n_frames, run.tracks.n_tracks
    assert layer.data.shape == (T * N, 3)
    # exactly the core simulation of the same network and parameters
    net = Network.from_run(run, pillar_rim=True)
    sim = simulate(net, w.params(), run.tracks.time_s)
    expected = sim.positions_um / run.tracks.pixel_size_um
    np.testing.assert_allclose(layer.data[:, 1:].reshape(T, N, 2), expected, atol=1e-9)
    np.testing.assert_allclose(layer.data[:N, 1:], run.tracks.positions_px[0], atol=1e-9)  # rest at t=0
    # one point per node and frame: the layer shows the current frame's nodes
    np.testing.assert_array_equal(layer.data[:, 0], np.repeat(np.arange(T), N))
    assert w.params().E_kPa == 7.5
    lines = [ln.get_label() for ln in w.axes[0].get_lines()]
    assert "measured" in lines and "model" in lines


def test_model_widget_simulates_with_the_himces_cell_model(viewer_run, qtbot):
    """Active tension from the hiMCES cell model: the nodes are the core simulation with
    core.himces.tension_source (as ``eht-vp simulate --active-tension himces``)."""
    from napari_eht_vp._napari.widgets.model import ModelWidget
    from napari_eht_vp.core.himces.source import tension_source
    from napari_eht_vp.core.model import Network, simulate

    viewer, run = viewer_run
    w = ModelWidget(viewer)
    qtbot.addWidget(w)
    w.runner.wait()
    w.tension_kind.setCurrentIndex(w.tension_kind.findData("himces"))
    assert w.himces_box.isVisibleTo(w)
    w.simulate()
    assert w.runner.wait(600) == "done", w.runner.status.text()
    T, N = run.tracks.n_frames, run.tracks.n_tracks
    p = w.params()
    source = tension_source("himces", p.twitch, mode="shortening", condition="normoxia", severity=1)
    sim = simulate(Network.from_run(run, pillar_rim=True), p.replace(twitch=source), run.tracks.time_s)
    layer = viewer.layers["model nodes"]
    np.testing.assert_allclose(layer.data[:, 1:].reshape(T, N, 2), sim.positions_um / run.tracks.pixel_size_um,
                               atol=1e-9)
    assert "hiMCES" in w.status.text()


def test_fit_widget_runs_loop_shows_steps_residual_and_exports(viewer_run, qtbot, tmp_path):
    import json

    from napari_eht_vp._napari.widgets.fit import FitWidget
    from napari_eht_vp.core.fit import DiagnoseOptions, FitOptions

    viewer, run = viewer_run
    w = FitWidget(viewer)
    qtbot.addWidget(w)
    w.fit_form.set_value(FitOptions(max_rows=3, max_cols=6, max_nfev=15))
    w.diag_form.set_value(DiagnoseOptions(max_effects=1, n_refit=1, max_nfev=10))
    assert w.fit_form.value().max_cols == 6
    w.run()
    assert w.runner.wait() == "done", w.runner.status.text()
    rep = w.result["report"]
    assert w.table.rowCount() == 1 + len(rep.steps)
    assert float(w.table.item(0, 2).text()) == pytest.approx(rep.base_fit.rms_train_um, rel=1e-2)
    last = w.table.item(w.table.rowCount() - 1, 2).text()
    assert last.endswith(f"{rep.final_fit.rms_train_um:.3g}")
    # residual vectors: one per node and frame, at the measured positions, measured − model
    layer = [lyr for lyr in viewer.layers if L.role_of(lyr) == "residual"][0]
    m = rep.problem.measured
    T, N = m.disp_um.shape[:2]
    assert layer.data.shape == (T * N, 2, 3)
    factor = L.eht_meta(layer.metadata)["exaggeration_px_per_um"]
    r = m.disp_um - rep.final_fit.prediction.disp_um
    np.testing.assert_allclose(layer.data[:, 1, 1:] / factor, r.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(layer.data[:, 0, 1:], ((m.rest_um[None] + m.disp_um) / 4.0).reshape(-1, 2))
    assert np.percentile(np.hypot(layer.data[:, 1, 1], layer.data[:, 1, 2]), 99) == pytest.approx(12.0)
    # per-node map drawn
    assert len(w.ax.collections) == 1 and len(w.ax.collections[0].get_offsets()) == N
    # export
    w.export(tmp_path / "report")
    w.runner.wait()
    d = json.loads((tmp_path / "report" / "report.json").read_text())
    for key in ("rms_before_um", "rms_after_um", "effects_added", "steps"):
        assert key in d
    assert d["rms_before_um"] == pytest.approx(rep.rms_before_um, rel=1e-6)
    assert (tmp_path / "report" / "report.md").is_file()


def test_fit_tab_speaks_plain_words_and_folds_solver_settings(make_napari_viewer, qtbot):
    """The 4. Fit forms show labels with units and tooltips from core (no parameter names), the
    user's choices in view, solver settings folded; the stiffness estimate round-trips."""
    from napari_eht_vp._napari.widgets.fit import FitWidget
    from napari_eht_vp.core.fit import DiagnoseOptions, FitOptions

    w = FitWidget(make_napari_viewer())
    qtbot.addWidget(w)
    fields = {**w.diag_form.fields, **w.fit_form.fields}  # (both have a max_nfev)
    for name, fld in [*w.fit_form.fields.items(), *w.diag_form.fields.items()]:
        assert "_" not in fld.label and fld.label.split(" (")[0] != name.replace("_", " "), (name, fld.label)
        assert fld.widget.tooltip and len(fld.widget.tooltip) >= 25, name
    assert fields["E_kPa"].label == "expected tissue stiffness E (kPa)"
    assert fields["min_z"].label.endswith("(σ)")
    # in view: what the biologist decides; folded: iterations, weights, thresholds
    visible = {n for form in (w.fit_form, w.diag_form) for n, f in form.fields.items() if not f.info["advanced"]}
    assert {"E_kPa", "twitch_source", "max_effects"} <= visible
    assert not visible & {"max_nfev", "start_nfev", "alpha", "min_z", "bic_threshold", "force_weight"}
    assert w.fit_form.advanced.isAncestorOf(fields["max_nfev"].widget.native)  # in the folded section
    assert not w.fit_form.advanced.isAncestorOf(fields["E_kPa"].widget.native)
    assert w.diag_form.advanced.isAncestorOf(w.diag_form.fields["max_nfev"].widget.native)
    assert w.diag_form.advanced.isAncestorOf(fields["alpha"].widget.native)
    # the limits of the spin boxes keep every default (the fit runs with exactly FitOptions())
    assert w.fit_form.value() == FitOptions() and w.diag_form.value() == DiagnoseOptions()
    # the stiffness estimate: "no estimate" by default, a value when given, validated by core
    assert w.fit_form.value().E_kPa is None
    assert fields["E_kPa"].none_box.text == "no estimate"
    w.fit_form.set_value(FitOptions(E_kPa=8.0, heldout=0.25, twitch_source="himces"))
    opt = w.fit_form.value()
    assert (opt.E_kPa, opt.heldout, opt.twitch_source) == (8.0, 0.25, "himces")
    w.diag_form.set_value(DiagnoseOptions(max_effects=0))
    assert w.diag_form.value().max_effects == 0
    # a refused value is named by the labels shown, not by the parameter names of core
    from napari_eht_vp.core.errors import InputError

    fields["E_kPa"].editor.value = 500.0  # outside the plausible range 1-100 kPa
    with pytest.raises(InputError) as err:
        w.fit_form.value()
    msg = str(err.value)
    assert "“lowest plausible stiffness E (kPa)”/“highest plausible stiffness E (kPa)”" in msg, msg
    assert "_kPa" not in msg and err.value.param == "fit.E_kPa"  # the form section: fit.
