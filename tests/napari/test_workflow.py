"""The whole guided workflow on the sample, as a user walks it (issue 14's acceptance test):
open the recording, suggest an ROI, replace it by a drawn one, particles, pillars, track, move a
particle, cancel a re-run and edit again, simulate, fit, read the verdict and the parameters
from the panel, export, close, reopen the results folder and see everything again.

Every number is checked against the synthetic ground truth or against the core functions the
CLI calls. With ``EHT_VP_SCREENSHOTS=DIR`` the test also saves a screenshot of each step (the
ones in docs/gui.md come from ``EHT_VP_SCREENSHOTS=docs/screenshots xvfb-run -a python -m pytest
tests/napari/test_workflow.py -k whole``).
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from napari_eht_vp._napari import _layers as L

WINDOW = (1366, 768)  # the smallest common laptop screen: the layout is checked there


@pytest.fixture(scope="module")
def rec():
    from napari_eht_vp.core.synthetic import sample_recording

    return sample_recording()


@pytest.fixture(scope="module")
def movie(rec, tmp_path_factory):
    """The sample written as an ImageJ TIFF (a recording with a file, like a user's)."""
    from napari_eht_vp.core.video import write_tiff

    folder = tmp_path_factory.mktemp("data")
    return write_tiff(folder / "sample_eht.tif", rec.frames, rec.fps, rec.pixel_size_um)


def _truth_rms(rec, tracks):
    truth = rec.truth.positions_px(tracks.positions_px[tracks.reference_frame])
    return float(np.sqrt(((tracks.positions_px - truth) ** 2).sum(-1).mean()))


class Shots:
    """Screenshots of the window, when ``EHT_VP_SCREENSHOTS`` names a folder (never in CI)."""

    def __init__(self, viewer):
        self.viewer = viewer
        out = os.environ.get("EHT_VP_SCREENSHOTS")
        self.out = Path(out) if out else None

    def __call__(self, name, tab=None, dock=None, frame=None):
        if self.out is None:
            return
        from qtpy.QtWidgets import QApplication

        if dock is not None and tab is not None:
            dock.tabs.setCurrentWidget(tab)
        if frame is not None:
            step = list(self.viewer.dims.current_step)
            step[0] = frame
            self.viewer.dims.current_step = tuple(step)
        for _ in range(20):
            QApplication.processEvents()
        from PIL import Image

        arr = self.viewer.window.screenshot(path=None, canvas_only=False, flash=False)
        img = Image.fromarray(np.asarray(arr)[..., :3])
        img = img.resize((1100, round(img.height * 1100 / img.width)), Image.LANCZOS)
        img = img.quantize(colors=128, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        self.out.mkdir(parents=True, exist_ok=True)
        img.save(self.out / f"{name}.png", optimize=True)


def _open_workflow(viewer):
    viewer.window.resize(*WINDOW)
    _, dock = viewer.window.add_plugin_dock_widget("napari-eht-vp", "EHT workflow")
    return dock


def test_whole_workflow_on_the_sample(make_napari_viewer, qtbot, rec, movie, monkeypatch):
    import threading

    import napari_eht_vp.core.pipeline as pipeline
    from napari_eht_vp.core.fit import DiagnoseOptions, FitOptions
    from napari_eht_vp.core.particles import GridParams
    from napari_eht_vp.core.roi import suggest_roi

    # --- open the recording and the workflow ------------------------------------------------------
    viewer = make_napari_viewer(show=True)
    viewer.open(str(movie), plugin="napari-eht-vp")
    img = viewer.layers[0]
    assert L.role_of(img) == "image"
    w = _open_workflow(viewer)
    shot = Shots(viewer)
    setup, track, model, fit = w.setup, w.track, w.model, w.fit
    assert setup.physical() == (pytest.approx(rec.fps), pytest.approx(rec.pixel_size_um))  # from the file
    results = movie.parent / "sample_eht.eht-vp"
    assert Path(track.out_dir.text()) == results  # next to the recording, shown before the run

    # --- suggest an ROI, then draw one that replaces it -------------------------------------------------
    setup.suggest_roi()
    assert setup.runner.wait() == "done", setup.status.text()
    np.testing.assert_allclose(setup.roi(), suggest_roi(rec.frames), atol=1e-9)
    assert "ROI suggested" in setup.status.text()
    roi_layer = setup.roi_layer()
    drawn = np.asarray(rec.params.roi_polygon(), float)
    setup.draw_roi()
    assert L.same_layer(setup.roi_layer(), roi_layer) and roi_layer.mode == "add_polygon"  # draws into the ROI layer
    roi_layer.add_polygons([drawn])  # what the mouse does when the outline is closed
    assert len(roi_layer.data) == 1  # the drawn outline replaced the suggested one
    np.testing.assert_allclose(setup.roi(), drawn)
    assert L.same_layer(track.roi_picker.layer(), roi_layer)
    np.testing.assert_allclose(track.session().roi, drawn)

    # --- pillars and particles ---------------------------------------------------------------------
    layer = setup.new_pillar_layer()  # "Place pillars": a new, tagged pillar layer in 'add' mode
    assert L.role_of(layer) == "pillars" and layer.mode == "add"
    assert L.same_layer(track.pillar_picker.layer(), layer)  # every step follows the new layer
    setup.find_pillars()  # "Find pillars": both tops detected in the first frame
    assert setup.runner.wait() == "done", setup.status.text()
    pillars = setup.pillars()
    truth = rec.params.pillar_points()
    for side in ("left", "right"):
        np.testing.assert_allclose(pillars[side], np.asarray(truth[side], float), atol=0.5)
    assert L.same_layer(setup.pillar_layer(), layer) and len(layer.data) == 2
    setup.pillar_form.field("stiffness_uN_per_um").set(2.0)
    setup.apply_metadata()
    setup.grid_form.set_value(GridParams(rows=3, cols=8))
    setup.generate_grid()
    assert setup.runner.wait() == "done", setup.status.text()
    assert "24 virtual particles" in setup.status.text() and "ROI first" not in setup.status.text()
    points = setup.particles_layer()
    assert L.same_layer(track.particles_picker.layer(), points)
    assert not any(L.same_layer(points, x) for x in track.pillar_picker.items())
    shot("setup", setup, w)

    # --- track (in a worker; the pipeline is the CLI's) ---------------------------------------------------
    threads = []
    orig = pipeline.run_track

    def spy(*a, **k):
        threads.append(threading.current_thread() is threading.main_thread())
        return orig(*a, **k)

    monkeypatch.setattr(pipeline, "run_track", spy)
    track.flow_form.widget("method").value = "dis"
    track.run()
    assert track.runner.wait(300) == "done", track.status.text()
    assert threads == [False]
    tl = track.tracks_layer
    tracks = L.tracks_from_layer(tl.data, tl.features, tl.metadata, tl.scale)
    assert tracks.n_tracks == 24 and tracks.n_frames == 60
    rms = _truth_rms(rec, tracks)
    print(f"\nGUI tracks vs ground truth: RMS {rms:.4f} px")
    assert rms < 0.1, rms
    gain = L.eht_meta(tl.metadata)["display_gain"]
    assert gain > 1 and f"motion ×{gain:g}" in tl.name  # 2 px motion is drawn magnified, and says so
    assert (results / "tracks.csv").is_file() and str(results) in track.status.text()
    discs = track.discs_layer
    assert L.role_of(discs) == "pillar_discs" and discs.data.shape == (2 * 60, 3)
    truth_force = rec.truth.force_uN(2.0).force_uN
    np.testing.assert_allclose(track.plot.force.force_uN, truth_force, atol=0.05 * np.abs(truth_force).max())
    assert track.plot.table.rowCount() >= 1
    assert "beats/min" in track.plot.table.horizontalHeaderItem(1).text()
    np.testing.assert_allclose(points.features["quality"], tracks.quality)
    assert set(np.asarray(points.symbol).astype(str)) == {"disc"}  # all trustworthy on the sample
    import dataclasses

    q = tracks.quality.copy()
    q[[2, 7]] = 0.2  # two doubtful particles: drawn as large red ✕
    track._mark_quality(dataclasses.replace(track.tracks, quality=q))
    sym = np.asarray(points.symbol).astype(str)
    assert list(np.flatnonzero(sym == "x")) == [2, 7] and points.size[2] > points.size[0]
    track._mark_quality(track.tracks)
    shot("track", track, w, frame=int(np.argmax(truth_force)))

    # --- move a particle: only it is re-tracked, from the kept flow ----------------------------------------
    before = track.tracks.positions_px.copy()
    data = points.data.copy()
    data[3] += [1.5, -2.0]
    points.data = data
    assert track.runner.wait() == "done", track.status.text()
    after = track.tracks.positions_px
    assert list(np.flatnonzero(np.abs(after - before).max(axis=(0, 2)) > 1e-9)) == [3]
    moved = np.sqrt(((after[:, 3:4] - rec.truth.positions_px(data[3:4])) ** 2).sum(-1).mean())
    assert moved < 0.1, moved

    # --- start a re-run, cancel it, edit again: the earlier flow still serves ----------------------------
    cache = track.cache
    track.run()
    track.runner.cancel()
    assert track.runner.wait() == "cancelled"
    assert track.cache is cache and cache.complete and track.tracks_layer in viewer.layers
    data = points.data.copy()
    data[5] += [-1.0, 1.0]
    points.data = data
    assert track.runner.wait() == "done", track.status.text()
    again = track.tracks.positions_px
    assert np.sqrt(((again[:, 5:6] - rec.truth.positions_px(data[5:6])) ** 2).sum(-1).mean()) < 0.1
    edited = track.tracks

    # --- model: starts from the measurement, then simulate --------------------------------------------
    model.runner.wait()  # "start from the measurement" ran when the tracks arrived
    measured_rate = track.run_data.summary["metrics"]["force"]["rate_hz"]
    p = model.params()
    assert p.pillar_k_uN_per_um == pytest.approx(2.0)
    if np.isfinite(measured_rate or np.nan):
        assert p.twitch.rate_hz == pytest.approx(measured_rate, rel=0.1)
    model.simulate()
    assert model.runner.wait() == "done", model.status.text()
    nodes = model.nodes_layer
    assert nodes.data.shape == (60 * 24, 3) and f"×{gain:g}" in nodes.name  # same magnification as the tracks
    # started from the measurement: the simulated twitch has the measured timing and size
    sim_f = model.result["force"].force_uN
    t = model.result["force"].time_s
    print(f"model from the measurement: peak {sim_f.max():.2f} uN at {t[np.argmax(sim_f)]:.3f} s; measured "
          f"{truth_force.max():.2f} uN at {t[np.argmax(truth_force)]:.3f} s")
    assert abs(t[np.argmax(sim_f)] - t[np.argmax(truth_force)]) <= 0.05
    assert sim_f.max() == pytest.approx(truth_force.max(), rel=0.25)
    shot("model", model, w, frame=int(np.argmax(truth_force)))

    # --- fit: verdict and parameters in the panel -----------------------------------------------------
    fit.fit_form.set_value(FitOptions(max_rows=3, max_cols=6, max_nfev=15))
    fit.diag_form.set_value(DiagnoseOptions(max_effects=1, n_refit=1, max_nfev=10))
    fit.run()
    assert fit.runner.wait(300) == "done", fit.status.text()
    rep = fit.result["report"]
    text = fit.verdict.text()
    assert text.startswith("<b>The model") and f"{rep.final_fit.rms_train_um:.3g} µm RMS left" in text
    assert text.index("RMS left") < text.index("Added")  # how well it fits comes first
    rows = rep.final_fit.parameter_table()
    assert fit.params_table.rowCount() >= len(rows)  # fitted ones, then any held at a prior
    shown = [fit.params_table.item(i, 0).text() for i in range(fit.params_table.rowCount())]
    for key in getattr(rep.final_fit, "held", None) or {}:
        assert any(key in t and "held" in t for t in shown) or key in {r["name"] for r in rows}
    for i, r in enumerate(rows):
        assert fit.params_table.item(i, 1).text().startswith(f"{r['value']:.4g}")
    assert "±" in "".join(fit.params_table.item(i, 1).text() for i in range(len(rows)))
    assert fit.table.rowCount() == 1 + len(rep.steps)
    assert fit.ax.get_xlabel() == "x (µm)"  # the residual map is in µm like everything else
    assert L.role_of(fit.nodes_layer) == "model" and L.role_of(fit.vectors_layer) == "residual"
    points.selected_data = {4}  # measured vs model for the selected particle
    labels = [ln.get_label() for ln in fit.ax_trace.get_lines()]
    assert f"#{int(points.features['id'][4])} measured" in labels
    points.selected_data = set()
    fit.push_params()
    assert model.params().E_kPa == pytest.approx(rep.final_fit.values["E_kPa"], rel=1e-3)
    shot("fit", fit, w, frame=int(np.argmax(truth_force)))

    # --- export the report into the results folder --------------------------------------------------------
    fit.export(fit.default_report_folder())
    fit.runner.wait()
    d = json.loads((results / "report" / "report.json").read_text())
    assert d["rms_after_um"] == pytest.approx(rep.rms_after_um, rel=1e-6)

    # --- overlay movie, beside the results folder (not inside: the folder stays whole) ------------------
    import cv2

    movie_path = track.default_movie_path()
    assert movie_path.parent == results.parent
    track.save_movie(movie_path)
    assert track.runner.wait() == "done", track.status.text()
    cap = cv2.VideoCapture(str(movie_path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 60
    cap.release()

    # --- close, reopen the results folder: everything is back ---------------------------------------------
    viewer.close()
    viewer2 = make_napari_viewer(show=True)
    viewer2.open(str(results), plugin="napari-eht-vp")
    w2 = _open_workflow(viewer2)
    roles = {L.role_of(lyr): lyr for lyr in viewer2.layers}
    assert {"image", "roi", "pillars", "particles", "tracks", "pillar_tracks", "pillar_discs"} <= set(roles)
    assert roles["image"].data.shape == (60, 200, 500)
    np.testing.assert_allclose(L.roi_from_shapes(roles["roi"].data), drawn, atol=1e-6)
    assert L.pillars_from_points(roles["pillars"].data, roles["pillars"].features) == pytest.approx(pillars)
    pos, ids, _, _ = L.particles_from_points(roles["particles"].data, roles["particles"].features)
    np.testing.assert_allclose(pos, edited.positions_px[edited.reference_frame], atol=1e-5)
    t2 = roles["tracks"]
    back = L.tracks_from_layer(t2.data, t2.features, t2.metadata, t2.scale)
    np.testing.assert_allclose(back.positions_px, edited.positions_px, atol=1e-5)  # with both edits
    np.testing.assert_allclose(w2.track.plot.force.force_uN, truth_force, atol=0.05 * np.abs(truth_force).max())
    assert w2.track.plot.table.rowCount() >= 1
    assert L.same_layer(w2.fit.tracks_picker.layer(), t2) and L.same_layer(w2.model.tracks_picker.layer(), t2)  # ready for re-fitting
    assert w2.setup.pillar_stiffness() == pytest.approx((2.0, 2.0))
    Shots(viewer2)("reopened", w2.track, w2)


def test_pickers_offer_layers_of_their_role_and_follow_new_ones(make_napari_viewer, rec):
    from napari_eht_vp._napari.sample_data import sample_layers

    viewer = make_napari_viewer()
    for data, kwargs, kind in sample_layers(rec):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    w = _open_workflow(viewer)
    t = w.track
    pillars = viewer.layers["pillars"]
    offered = t.particles_picker.items()
    assert not any(L.same_layer(pillars, x) for x in offered)  # pillars are never offered as particles
    data, kwargs, _ = L.particles_layer_data([[100, 200], [100, 300]], [0, 1], [0, 0], [0, 1])
    first = viewer.add_points(data, **kwargs)
    second = viewer.add_points(data, **dict(kwargs, name="virtual particles 2"))
    assert L.same_layer(t.particles_picker.layer(), second) and L.same_layer(w.setup.particles_picker.layer(), second)
    viewer.layers.selection.active = first  # the user selects the other one in the layer list
    assert L.same_layer(t.particles_picker.layer(), first)
    mine = viewer.add_points([[10, 10]], name="my points")  # untagged: may be picked, never jumped to
    assert L.same_layer(t.particles_picker.layer(), first)
    assert any(L.same_layer(mine, x) for x in t.particles_picker.items())
    assert any(L.same_layer(mine, x) for x in t.pillar_picker.items())


def test_closing_the_viewer_stops_a_running_worker(make_napari_viewer, qtbot, rec, tmp_path):
    from napari_eht_vp._napari.sample_data import sample_layers

    viewer = make_napari_viewer()
    for data, kwargs, kind in sample_layers(rec):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    w = _open_workflow(viewer)
    w.setup.set_roi(rec.params.roi_polygon())
    w.track.out_dir.setText(str(tmp_path / "results"))
    w.track.flow_form.widget("method").value = "tvl1"
    worker = w.track.run()
    qtbot.waitUntil(lambda: w.track.runner.bar.maximum() > 0, timeout=60000)
    cancel_flag = w.track.runner._holder["cancel"]
    done = []
    worker.finished.connect(lambda: done.append(1))
    viewer.close()
    assert cancel_flag.is_set()
    qtbot.waitUntil(lambda: bool(done), timeout=60000)


def test_sample_data_contribution(make_napari_viewer):
    viewer = make_napari_viewer()
    viewer.open_sample("napari-eht-vp", "synthetic_eht")
    img = viewer.layers["synthetic EHT"]
    assert img.data.shape == (60, 200, 500)
    np.testing.assert_allclose(img.scale, (1, 4.0, 4.0))
    assert L.eht_meta(img.metadata)["fps"] == 100.0
    assert L.role_of(viewer.layers["pillars"]) == "pillars"


def test_params_validation_errors_point_at_their_field(make_napari_viewer):
    """A Params error's ``param`` ("model.twitch.rise_s", "pillars.radius_px") names the form field
    of the same value (issue 11 point 5: the GUI maps param to a field)."""
    from napari_eht_vp._napari.widgets._messages import gui_message
    from napari_eht_vp._napari.widgets.workflow import WorkflowDock
    from napari_eht_vp.core.beats import BeatParams
    from napari_eht_vp.core.errors import InputError
    from napari_eht_vp.core.flow import TVL1Params
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.pillars import PillarParams
    from napari_eht_vp.core.twitch import HillTwitch

    dock = WorkflowDock(make_napari_viewer())
    fields = dock.model.runner.fields
    for make, where in ((lambda: ModelParams(E_kPa=-1.0), "3. Model"),
                        (lambda: ModelParams(twitch=HillTwitch(rise_s=-1.0)), "3. Model"),
                        (lambda: ModelParams(effects={"anisotropy": {"transverse_ratio": 50.0}}), "3. Model"),
                        (lambda: PillarParams(radius_px=0.2).validate(), "1. Setup ▸ Pillars"),
                        (lambda: TVL1Params(tau=0.5), "2. Track"),
                        (lambda: BeatParams(irregular_fraction=20.0), "2. Track ▸ Beat detection settings")):
        with pytest.raises(InputError) as e:
            make()
        label = fields[e.value.param]  # the form has a field of that name
        assert label.endswith(f"in {where}") and gui_message(e.value, fields).endswith(f"set {label}.")
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions

    # FitOptions / DiagnoseOptions share field names (max_nfev): "fit." / "diagnose." tell the forms apart
    for make, form in ((lambda: DiagnoseOptions(alpha=2.0), dock.fit.diag_form),
                       (lambda: FitOptions(heldout=5.0), dock.fit.fit_form),
                       (lambda: FitOptions(max_nfev=0), dock.fit.fit_form),
                       (lambda: DiagnoseOptions(max_nfev=0), dock.fit.diag_form)):
        with pytest.raises(InputError) as e:
            make()
        label = fields[e.value.param]
        name = e.value.param.rpartition(".")[2]
        assert label.startswith(f"“{form.fields[name].label}”") and label.endswith("in 4. Fit")
        assert gui_message(e.value, fields).endswith(f"set {label}.")
    assert fields["fit.max_nfev"] != fields["diagnose.max_nfev"]


def test_the_session_file_holds_the_track_model_and_fit_steps(make_napari_viewer, qtbot, textured_movie, tmp_path):
    """Session.model is a ModelParams: the GUI saves the Model step's parameters (and Track's flow
    and beat settings, and 4. Fit's fit/loop options with the E prior) into the session and shows
    them again when the session is loaded."""
    from napari_eht_vp._napari.widgets.workflow import WorkflowDock
    from napari_eht_vp.core.beats import BeatParams
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions
    from napari_eht_vp.core.flow import FlowParams
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.session import Session
    from napari_eht_vp.core.twitch import HillTwitch
    from napari_eht_vp.core.video import Video

    frames, _ = textured_movie
    viewer = make_napari_viewer()
    data, kwargs, _ = L.video_layer_data(Video.from_array(frames, fps=50.0, pixel_size_um=2.0), name="movie")
    viewer.add_image(data, **kwargs)
    dock = WorkflowDock(viewer)
    qtbot.addWidget(dock)
    mp = ModelParams(E_kPa=7.5, twitch=HillTwitch(peak_kPa=2.5, rate_hz=1.5))
    dock.model.set_params(mp)
    dock.track.set_flow_params(FlowParams(method="dis", reference_frame=4))
    dock.track.beat_form.set_value(BeatParams(tissue_thickness_um=120.0))
    dock.fit.fit_form.fields["E_kPa"].set(14.0)  # the user's E prior, typed into 4. Fit
    dock.fit.fit_form.fields["max_rows"].set(5)
    dock.fit.diag_form.fields["max_effects"].set(2)
    path = dock.setup.save_session(tmp_path / "s.json")
    s = Session.load(path)
    assert isinstance(s.model, ModelParams) and s.model.E_kPa == 7.5 and s.model.twitch.peak_kPa == 2.5
    assert s.flow.method == "dis" and s.flow.reference_frame == 4 and s.beats.tissue_thickness_um == 120.0
    assert s.fit == FitOptions(E_kPa=14.0, max_rows=5) and s.diagnose == DiagnoseOptions(max_effects=2)

    dock.model.set_params(ModelParams())  # the forms move on ...
    dock.track.set_flow_params(FlowParams())
    dock.fit.fit_form.set_value(FitOptions())
    dock.fit.diag_form.set_value(DiagnoseOptions())
    dock.setup.load_session(path)  # ... and the session brings them back
    assert dock.model.params().E_kPa == 7.5 and dock.model.params().twitch.rate_hz == 1.5
    assert dock.track.flow_params().method == "dis" and dock.track.flow_params().reference_frame == 4
    assert dock.track.beat_form.value().tissue_thickness_um == 120.0
    assert dock.fit.fit_form.value() == FitOptions(E_kPa=14.0, max_rows=5)
    assert dock.fit.diag_form.value() == DiagnoseOptions(max_effects=2)
