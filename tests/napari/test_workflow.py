"""The whole guided workflow on the synthetic sample: Setup → Track (in a worker) → edits →
export, compared with the synthetic ground truth."""

import numpy as np
import pandas as pd
import pytest

from napari_eht_vp._napari import _layers as L


@pytest.fixture(scope="module")
def rec():
    from napari_eht_vp.core.synthetic import sample_recording

    return sample_recording()


@pytest.fixture
def viewer_sample(make_napari_viewer, rec):
    from napari_eht_vp._napari.sample_data import sample_layers

    viewer = make_napari_viewer()
    for data, kwargs, kind in sample_layers(rec):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    return viewer


def _setup(viewer, qtbot, rec, rows=3, cols=8):
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.particles import GridParams

    setup = SetupWidget(viewer)
    qtbot.addWidget(setup)
    setup.pillar_form._fields["stiffness_uN_per_um"].none_box.setChecked(False)
    setup.stiffness.setValue(2.0)
    setup.apply_metadata()
    setup.set_roi(rec.params.roi_polygon())
    setup.grid_form.set_value(GridParams(rows=rows, cols=cols))
    setup.generate_grid()
    qtbot.waitUntil(lambda: not setup.runner.running, timeout=20000)
    assert setup.runner.last_state == "done", setup.runner.status.text()
    return setup


def _track(viewer, qtbot, method="dis"):
    from napari_eht_vp._napari.widgets.track import TrackWidget

    track = TrackWidget(viewer)
    qtbot.addWidget(track)
    track.flow_form.editor("method").setCurrentIndex(track.flow_form.editor("method").findData(method))
    return track


def _run(track, qtbot, timeout=120000):
    track.run()
    qtbot.waitUntil(lambda: not track.runner.running, timeout=timeout)
    assert track.runner.last_state == "done", track.runner.status.text()


def _truth_rms(rec, tracks):
    truth = rec.truth.positions_px(tracks.positions_px[tracks.reference_frame])
    return float(np.sqrt(((tracks.positions_px - truth) ** 2).sum(-1).mean()))


def test_sample_data_contribution(make_napari_viewer):
    viewer = make_napari_viewer()
    viewer.open_sample("napari-eht-vp", "synthetic_eht")
    img = viewer.layers["synthetic EHT"]
    assert img.data.shape == (60, 200, 500)
    np.testing.assert_allclose(img.scale, (1, 4.0, 4.0))
    assert L.eht_meta(img.metadata)["fps"] == 100.0
    assert L.role_of(viewer.layers["pillars"]) == "pillars"


def test_suggest_roi_runs_core_in_worker(viewer_sample, qtbot, rec):
    """The button shows exactly what core.roi.suggest_roi returns for the layer's frames and
    pillar points (the quality of the suggestion is tested in tests/core)."""
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.roi import suggest_roi

    setup = SetupWidget(viewer_sample)
    qtbot.addWidget(setup)
    setup.suggest_roi()
    qtbot.waitUntil(lambda: not setup.runner.running, timeout=30000)
    assert setup.runner.last_state == "done", setup.runner.status.text()
    expected = suggest_roi(rec.frames, pillars=rec.params.pillar_points())
    np.testing.assert_allclose(setup.roi(), expected)
    assert L.role_of(setup.roi_layer()) == "roi"


def test_workflow_tracks_match_ground_truth_and_edits_retrack_one_particle(viewer_sample, qtbot, rec, tmp_path,
                                                                           monkeypatch):
    import threading

    import napari_eht_vp.core.pipeline as pipeline

    threads = []
    orig_run_track = pipeline.run_track

    def spy(*a, **k):
        threads.append(threading.current_thread() is threading.main_thread())
        return orig_run_track(*a, **k)

    monkeypatch.setattr(pipeline, "run_track", spy)
    viewer = viewer_sample
    _setup(viewer, qtbot, rec)
    track = _track(viewer, qtbot)
    _run(track, qtbot)
    assert threads == [False]  # the pipeline ran once, in a worker thread

    layer = viewer.layers["VP tracks"]
    assert L.role_of(layer) == "tracks"
    tracks = L.tracks_from_layer(layer.data, layer.features, layer.metadata, layer.scale)
    assert tracks.n_tracks == 24 and tracks.n_frames == 60
    rms = _truth_rms(rec, tracks)
    print(f"\nGUI tracks vs ground truth: RMS {rms:.4f} px")
    assert rms < 0.1, rms
    assert {"disp_par_um", "disp_perp_um", "vel_par_um_s", "quality", "disp_um"} <= set(layer.features.columns)
    assert layer.color_by == "disp_um"
    assert "pillar tracks" in viewer.layers
    # the plot dock got the force (stiffness 2 µN/µm) and the beats
    assert track.plot is not None and track.plot.force.has_force
    truth_force = rec.truth.force_uN(2.0).force_uN
    print(f"force: max |error| {np.abs(track.plot.force.force_uN - truth_force).max():.4f} uN of peak "
          f"{truth_force.max():.3f} uN")
    np.testing.assert_allclose(track.plot.force.force_uN, truth_force, atol=0.05 * np.abs(truth_force).max())
    assert track.plot.table.rowCount() >= 1

    # select two particles: the plot shows them
    points = viewer.layers["virtual particles"]
    np.testing.assert_allclose(points.features["quality"], tracks.quality)
    points.selected_data = {0, 5}
    assert list(track.plot.selected_index()) == [0, 5]

    # move one particle by (1.5, -2) px: only its track changes, the flow is not recomputed
    before = track.tracks.positions_px.copy()
    data = points.data.copy()
    data[3] += [1.5, -2.0]
    calls = []
    import napari_eht_vp.core.tracking as tracking_mod
    orig = tracking_mod.track_points
    tracking_mod.track_points = lambda *a, **k: calls.append(1) or orig(*a, **k)
    try:
        points.data = data  # emits events.data with action "changed"
        qtbot.waitUntil(lambda: not track.edit_runner.running and track.edit_runner.last_state is not None,
                        timeout=20000)
    finally:
        tracking_mod.track_points = orig
    assert track.edit_runner.last_state == "done", track.edit_runner.status.text()
    assert not calls
    after = track.tracks.positions_px
    changed = np.flatnonzero(np.abs(after - before).max(axis=(0, 2)) > 1e-9)
    assert list(changed) == [3]
    np.testing.assert_allclose(after[track.tracks.reference_frame, 3], data[3])
    # the moved particle follows the true motion of its new rest position
    truth = rec.truth.positions_px(data[3:4])
    moved_rms = np.sqrt(((after[:, 3:4] - truth) ** 2).sum(-1).mean())
    print(f"moved particle vs ground truth: RMS {moved_rms:.4f} px")
    assert moved_rms < 0.1
    layer_tracks = L.tracks_from_layer(layer.data, layer.features, layer.metadata, layer.scale)
    np.testing.assert_allclose(layer_tracks.positions_px, after)

    # add a particle and delete another
    points.add([[100.0, 250.0]])
    qtbot.waitUntil(lambda: not track.edit_runner.running and track.tracks.n_tracks == 25, timeout=20000)
    new_id = int(points.features["id"].iloc[-1])
    assert new_id == 24
    points.selected_data = {0}
    points.remove_selected()
    qtbot.waitUntil(lambda: not track.edit_runner.running and track.tracks.n_tracks == 24, timeout=20000)
    assert 0 not in track.tracks.track_id and new_id in track.tracks.track_id

    # export: the run folder with the edited tracks
    track.export(tmp_path / "export")
    qtbot.waitUntil(lambda: not track.runner.running, timeout=20000)
    df = pd.read_csv(tmp_path / "export" / "tracks.csv")
    assert sorted(df["track_id"].unique()) == sorted(track.tracks.track_id.tolist())
    assert len(df) == 24 * 60
    moved = df[df["track_id"] == 3].sort_values("frame")
    np.testing.assert_allclose(moved[["y_px", "x_px"]].to_numpy(), after[:, 3], atol=1e-5)
    for name in ("force.csv", "pillars.csv", "beats.csv", "summary.json", "session.json"):
        assert (tmp_path / "export" / name).is_file(), name
    f = pd.read_csv(tmp_path / "export" / "force.csv")
    np.testing.assert_allclose(f["force_uN"], truth_force, atol=0.05 * np.abs(truth_force).max())


def test_cancel_running_tracking(viewer_sample, qtbot, rec):
    viewer = viewer_sample
    _setup(viewer, qtbot, rec, rows=2, cols=4)
    track = _track(viewer, qtbot, method="tvl1")  # slow enough to cancel
    track.run()
    qtbot.waitUntil(lambda: track.runner.bar.maximum() > 0 and track.runner.bar.value() >= 1, timeout=60000)
    track.runner.cancel()
    qtbot.waitUntil(lambda: not track.runner.running, timeout=60000)
    assert track.runner.last_state == "cancelled"
    assert "VP tracks" not in viewer.layers
    assert track.run_button.isEnabled()


def test_closing_the_widget_stops_its_worker(viewer_sample, qtbot, rec):
    viewer = viewer_sample
    _setup(viewer, qtbot, rec, rows=2, cols=4)
    track = _track(viewer, qtbot, method="tvl1")
    worker = track.run()
    qtbot.waitUntil(lambda: track.runner.bar.maximum() > 0, timeout=60000)
    track.close()
    qtbot.waitUntil(lambda: worker.abort_requested or not track.runner.running, timeout=5000)
    qtbot.waitUntil(lambda: not track.runner.running, timeout=60000)
    assert track.runner.last_state == "cancelled"


def test_widgets_from_the_plugins_menu(make_napari_viewer):
    viewer = make_napari_viewer()
    from napari_eht_vp._napari.widgets.fit import FitWidget
    from napari_eht_vp._napari.widgets.model import ModelWidget
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp._napari.widgets.track import TrackWidget

    for name, cls in (("1. Setup", SetupWidget), ("2. Track", TrackWidget), ("3. Model", ModelWidget),
                      ("4. Fit and diagnose", FitWidget)):
        dock, widget = viewer.window.add_plugin_dock_widget("napari-eht-vp", name)
        assert isinstance(widget, cls)


def test_closing_the_viewer_stops_a_running_worker(make_napari_viewer, qtbot, rec):
    from napari_eht_vp._napari.sample_data import sample_layers
    from napari_eht_vp._napari.widgets.track import TrackWidget

    viewer = make_napari_viewer()
    for data, kwargs, kind in sample_layers(rec):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    _setup(viewer, qtbot, rec, rows=2, cols=4)
    dock, track = viewer.window.add_plugin_dock_widget("napari-eht-vp", "2. Track")
    track.flow_form.editor("method").setCurrentIndex(track.flow_form.editor("method").findData("tvl1"))
    worker = track.run()
    qtbot.waitUntil(lambda: track.runner.bar.maximum() > 0, timeout=60000)
    cancel_flag = track.runner._holder["cancel"]
    done = []
    worker.finished.connect(lambda: done.append(1))
    viewer.close()
    assert cancel_flag.is_set()
    qtbot.waitUntil(lambda: bool(done), timeout=60000)
