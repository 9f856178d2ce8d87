"""Reader, writer and layer conversions (no viewer needed)."""

import numpy as np
import pandas as pd
import pytest

from napari_eht_vp._napari import _layers as L
from napari_eht_vp._napari.reader import get_reader
from napari_eht_vp._napari.writer import write_points, write_tracks
from napari_eht_vp.core.errors import InputError, MetadataError
from napari_eht_vp.core.tracks import Tracks


def _tracks(T=8, N=5, seed=0):
    rng = np.random.default_rng(seed)
    rest = rng.uniform(10, 90, (N, 2))
    t = np.arange(T)[:, None, None]
    pos = rest[None] + np.array([0.2, -1.5])[None, None] * np.sin(np.pi * t / T) + rng.normal(0, 0.01, (T, N, 2))
    return Tracks(positions_px=pos, track_id=np.arange(N) * 3 + 1, row=np.arange(N) % 2, col=np.arange(N) // 2,
                  fps=25.0, pixel_size_um=1.6, axis_yx=[0.1, 0.995], reference_frame=0,
                  quality=np.linspace(0.2, 1, N))


def _layer_attrs(kwargs):
    return {"features": pd.DataFrame(kwargs["features"]), "metadata": kwargs["metadata"], "scale": kwargs["scale"],
            "name": kwargs["name"]}


def test_tracks_layer_round_trip_keeps_everything():
    tr = _tracks()
    data, kwargs, kind = L.tracks_layer_data(tr)
    assert kind == "tracks"
    assert data.shape == (tr.n_frames * tr.n_tracks, 4)
    assert np.all(np.diff(data[:, 0]) >= 0)  # sorted by id
    assert kwargs["scale"] == (1.0, 1.6, 1.6)
    disp = np.hypot(kwargs["features"]["disp_par_um"], kwargs["features"]["disp_perp_um"])
    np.testing.assert_allclose(kwargs["features"]["disp_um"], disp)
    back = L.tracks_from_layer(data, pd.DataFrame(kwargs["features"]), kwargs["metadata"], kwargs["scale"])
    np.testing.assert_allclose(back.positions_px, tr.positions_px)
    np.testing.assert_array_equal(back.track_id, tr.track_id)
    np.testing.assert_array_equal(back.row, tr.row)
    np.testing.assert_array_equal(back.col, tr.col)
    np.testing.assert_allclose(back.quality, tr.quality)
    np.testing.assert_allclose(back.axis_yx, tr.axis_yx)
    assert back.fps == 25.0 and back.pixel_size_um == 1.6


def test_tracks_writer_reader_round_trip(tmp_path):
    tr = _tracks()
    data, kwargs, _ = L.tracks_layer_data(tr)
    out = write_tracks(str(tmp_path / "tracks"), data, _layer_attrs(kwargs))
    assert out == [str(tmp_path / "tracks.csv")]
    df = pd.read_csv(out[0])
    assert list(df.columns)[:4] == ["track_id", "row", "col", "frame"]
    assert len(df) == tr.n_frames * tr.n_tracks
    np.testing.assert_allclose(df["x_um"], df["x_px"] * 1.6, atol=1e-5)
    reader = get_reader(out[0])
    assert reader is not None
    [(data2, kwargs2, kind2)] = reader(out[0])
    assert kind2 == "tracks"
    np.testing.assert_allclose(data2, data, atol=1e-6)
    back = L.tracks_from_layer(data2, kwargs2["features"], kwargs2["metadata"], kwargs2["scale"])
    np.testing.assert_allclose(back.positions_px, tr.positions_px, atol=1e-6)
    assert back.fps == pytest.approx(25.0) and back.pixel_size_um == pytest.approx(1.6)
    np.testing.assert_allclose(back.quality, tr.quality, atol=1e-4)


def test_tracks_writer_needs_fps_and_complete_tracks(tmp_path):
    tr = _tracks()
    data, kwargs, _ = L.tracks_layer_data(tr)
    attrs = _layer_attrs(kwargs)
    attrs["metadata"] = {}
    with pytest.raises(MetadataError, match="frame rate"):
        write_tracks(str(tmp_path / "x.csv"), data, attrs)
    with pytest.raises(InputError, match="every frame"):
        write_tracks(str(tmp_path / "x.csv"), data[1:], _layer_attrs(kwargs))


def test_points_writer_reader_round_trip(tmp_path):
    data, kwargs, _ = L.particles_layer_data([[10.5, 20.25], [30, 40], [50, 60]], [0, 1, 7], [0, 0, 1], [0, 1, 0],
                                             pixel_size_um=2.0)
    out = write_points(str(tmp_path / "vps.csv"), data, _layer_attrs(kwargs))
    df = pd.read_csv(out[0])
    assert list(df.columns) == ["point", "y_px", "x_px", "y_um", "x_um", "id", "row", "col"]
    np.testing.assert_allclose(df["y_um"], [21.0, 60.0, 100.0])
    [(d2, k2, kind)] = get_reader(out[0])(out[0])
    assert kind == "points"
    np.testing.assert_allclose(d2, data)
    assert k2["metadata"]["eht_vp"]["role"] == "particles"
    assert k2["scale"] == (2.0, 2.0)
    pos, ids, row, col = L.particles_from_points(d2, k2["features"])
    np.testing.assert_array_equal(ids, [0, 1, 7])

    pdata, pk, _ = L.pillar_layer_data({"left": [[50, 10]], "right": [[52, 200], [48, 201]]}, 2.0)
    out = write_points(str(tmp_path / "pillars.csv"), pdata, _layer_attrs(pk))
    [(d3, k3, _)] = get_reader(out[0])(out[0])
    pil = L.pillars_from_points(d3, k3["features"])
    assert pil == {"left": [[50.0, 10.0]], "right": [[52.0, 200.0], [48.0, 201.0]]}


def test_particles_from_points_gives_new_ids_to_added_points():
    pos, ids, row, col = L.particles_from_points(
        [[1, 1], [2, 2], [3, 3], [4, 4]], {"id": [5, 6, np.nan, 5], "row": [0, 0, np.nan, 0], "col": [0, 1, np.nan, 0]})
    np.testing.assert_array_equal(ids, [5, 6, 7, 8])
    np.testing.assert_array_equal(row, [0, 0, -1, -1])


def test_pillars_without_side_feature_split_by_x():
    pil = L.pillars_from_points([[5, 300], [6, 20]], None)
    assert pil == {"left": [[6.0, 20.0]], "right": [[5.0, 300.0]]}
    with pytest.raises(InputError):
        L.pillars_from_points([[5, 300]], None)


def test_roi_from_shapes_takes_largest_polygon():
    small = np.array([[0, 0], [0, 2], [2, 2.0]])
    big = np.array([[0, 0], [0, 20], [10, 20], [10, 0.0]])
    np.testing.assert_array_equal(L.roi_from_shapes([small, big]), big)
    with pytest.raises(InputError, match="Suggest ROI"):
        L.roi_from_shapes([])


def test_reader_opens_tiff_with_metadata_and_rejects_others(tmp_path, textured_movie):
    from napari_eht_vp.core.video import write_tiff

    frames, _ = textured_movie
    p = write_tiff(tmp_path / "movie.tif", frames, fps=40.0, pixel_size_um=1.25)
    reader = get_reader(str(p))
    assert reader is not None
    [(data, kwargs, kind)] = reader(str(p))
    assert kind == "image"
    assert tuple(kwargs["scale"]) == (1.0, 1.25, 1.25)
    assert kwargs["metadata"]["eht_vp"]["fps"] == pytest.approx(40.0)
    np.testing.assert_array_equal(np.asarray(data[3]), frames[3])
    # not ours: other CSVs, text files, missing paths
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    (tmp_path / "notes.txt").write_text("hello")
    assert get_reader(str(tmp_path / "other.csv")) is None
    assert get_reader(str(tmp_path / "notes.txt")) is None
    assert get_reader(str(tmp_path / "missing.tif")) is None
    (tmp_path / "broken.tif").write_bytes(b"not a tiff at all")
    assert get_reader(str(tmp_path / "broken.tif")) is None


def test_reader_opens_run_folder(tmp_path):
    from napari_eht_vp.core.rundir import ForceTrace, make_summary, write_run

    tr = _tracks()
    force = ForceTrace(tr.time_s, np.ones(tr.n_frames), np.ones(tr.n_frames), 2.0, 2.0)
    roi = [[5.0, 5.0], [5.0, 95.0], [95.0, 95.0], [95.0, 5.0]]
    run = write_run(tmp_path / "run", tr, force, make_summary(
        "track", fps=25.0, pixel_size_um=1.6, axis_yx=tr.axis_yx.tolist(), reference_frame=0, roi=roi,
        pillars={"left": [[50.0, 2.0]], "right": [[50.0, 98.0]]}, video={"path": str(tmp_path / "gone.tif")}))
    layers = get_reader(str(run))(str(run))
    roles = [kw["metadata"]["eht_vp"]["role"] for _, kw, _ in layers]
    # no recording (its file is gone): ROI, pillars, particles at rest, tracks
    assert roles == ["roi", "pillars", "particles", "tracks"]
    (data, kwargs, kind) = layers[-1]
    assert kind == "tracks"
    sub = kwargs["metadata"]["eht_vp"]
    assert sub["run_dir"] == str(run) and sub["video_missing"] == str(tmp_path / "gone.tif")
    back = L.tracks_from_layer(data, pd.DataFrame(kwargs["features"]), kwargs["metadata"], kwargs["scale"])
    np.testing.assert_allclose(back.positions_px, tr.positions_px, atol=1e-5)
    np.testing.assert_allclose(layers[0][0][0], roi)
    pdata, pkw, _ = layers[2]
    np.testing.assert_allclose(pdata, tr.positions_px[0], atol=1e-5)
    np.testing.assert_allclose(pkw["features"]["quality"], tr.quality, atol=1e-6)


def test_opening_a_results_folder_fills_the_fit_step_from_its_session(make_napari_viewer, tmp_path):
    """The run folder's session.json (written by eht-vp track from the user's session) carries the
    fit/loop options: opening the folder shows them in 4. Fit, so the E prior is used again."""
    from napari_eht_vp._napari.widgets.workflow import WorkflowDock
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions
    from napari_eht_vp.core.rundir import ForceTrace, make_summary, write_run
    from napari_eht_vp.core.session import Session

    tr = _tracks(T=12)  # enough frames for 3. Model's fit of the run (>= 10)
    force = ForceTrace(tr.time_s, np.ones(tr.n_frames), np.ones(tr.n_frames), 2.0, 2.0)
    summary = make_summary("track", fps=25.0, pixel_size_um=1.6, axis_yx=tr.axis_yx.tolist(), reference_frame=0,
                           pillars={"left": [[50.0, 2.0]], "right": [[50.0, 98.0]]})
    fit, diag = FitOptions(E_kPa=14.0, max_rows=5), DiagnoseOptions(max_effects=2)

    def session_json(folder):
        Session(fit=fit, diagnose=diag).save(folder / "session.json", folder=folder)

    run = write_run(tmp_path / "run", tr, force, summary, extra=session_json)
    viewer = make_napari_viewer()
    dock = WorkflowDock(viewer)
    assert dock.fit.fit_form.value() == FitOptions()
    dock.open_results(run)
    assert dock.fit.fit_form.value() == fit and dock.fit.diag_form.value() == diag


def test_opening_a_results_folder_fills_the_model_step_from_its_session(make_napari_viewer, tmp_path):
    """A session saved with model parameters (copied by eht-vp track into the run folder): opening
    the folder shows them in 3. Model, with the run's pillar stiffness, instead of an estimate from
    the measurement; a folder whose session has no model still gets the estimate."""
    from napari_eht_vp._napari.widgets.workflow import WorkflowDock
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.rundir import ForceTrace, make_summary, write_run
    from napari_eht_vp.core.session import Session

    tr = _tracks(T=12)
    force = ForceTrace(tr.time_s, np.ones(tr.n_frames), np.ones(tr.n_frames), 2.0, 3.0)
    model = ModelParams(E_kPa=23.0, thickness_um=150.0, effects={"anisotropy": {"transverse_ratio": 0.4}})

    def run_with(name, session):
        summary = make_summary("track", fps=25.0, pixel_size_um=1.6, axis_yx=tr.axis_yx.tolist(), reference_frame=0,
                               pillars={"left": [[50.0, 2.0]], "right": [[50.0, 98.0]]},
                               pillar_stiffness_uN_per_um=[2.0, 3.0])
        return write_run(tmp_path / name, tr, force, summary,
                         extra=lambda folder: session.save(folder / "session.json", folder=folder))

    viewer = make_napari_viewer()
    dock = WorkflowDock(viewer)
    try:
        dock.open_results(run_with("with_model", Session(model=model)))
        assert dock.model.params() == model.replace(pillar_k_uN_per_um=2.0, pillar_k_right_uN_per_um=3.0)
        assert not dock.model.runner.running and dock.model.source == "the results folder's session.json"
        dock.open_results(run_with("without_model", Session()))
        assert dock.model.runner.running  # no saved model: estimated from the measurement as before
    finally:
        dock.stop_workers()


def test_display_magnification_is_drawn_only():
    """Tracks drawn with the motion ×10: the drawn displacement is 10× the true one, the name
    says so, and reading the layer back gives the true positions."""
    tr = _tracks()
    data1, kw1, _ = L.tracks_layer_data(tr)
    data10, kw10, _ = L.tracks_layer_data(tr, gain=10)
    assert kw10["name"] == "VP tracks (motion ×10)"
    rest = np.repeat(tr.positions_px[0][np.argsort(tr.track_id)], tr.n_frames, axis=0)
    np.testing.assert_allclose(data10[:, 2:] - rest, 10 * (data1[:, 2:] - rest), atol=1e-9)
    np.testing.assert_allclose(kw10["features"]["disp_um"], kw1["features"]["disp_um"])  # true values
    back = L.tracks_from_layer(data10, pd.DataFrame(kw10["features"]), kw10["metadata"], kw10["scale"])
    np.testing.assert_allclose(back.positions_px, tr.positions_px, atol=1e-9)
    # automatic: the largest offered gain that draws the 95th-percentile motion <= 25 px
    d = np.hypot(*np.moveaxis(tr.positions_px - tr.positions_px[0], -1, 0))
    g = L.auto_gain(tr)
    assert g in L.DISPLAY_GAINS and g * np.percentile(d, 95) <= L.AUTO_GAIN_TARGET_PX
    bigger = [x for x in L.DISPLAY_GAINS if x > g]
    assert not bigger or bigger[0] * np.percentile(d, 95) > L.AUTO_GAIN_TARGET_PX


def test_gui_messages_put_the_problem_first_and_name_gui_fields():
    from napari_eht_vp._napari.widgets._messages import gui_message
    from napari_eht_vp.core.errors import VideoReadError

    m = gui_message(VideoReadError("/data/very/long/folder/movie.tif", "not a TIFF file.", "Export a TIFF stack."))
    assert m.startswith("not a TIFF file.") and m.endswith("(file: /data/very/long/folder/movie.tif)")
    m = gui_message(MetadataError("Tracking needs the frame rate; pass --fps (frames/s) or set it in the session."))
    assert "--fps" not in m and "frame rate in 1. Setup" in m
    m = gui_message(InputError("No ROI: pass --roi ROI.json, --auto-roi, or a session with an ROI."))
    assert m.startswith("No ROI:") and "--" not in m and "Suggest ROI" in m
    m = gui_message(InputError("/runs/a: no tracks.csv here."))
    assert m == "no tracks.csv here. (file: /runs/a)"
    # an error naming its parameter points at the panel's field for it (not at a flag)
    err = InputError("Grid inset must be >= 0 px (got -1). Use --inset.", param="grid.inset_px")
    m = gui_message(err, {"grid.inset_px": "“distance from the edge (px)” in 1. Setup"})
    assert m == "Grid inset must be >= 0 px (got -1). Set “distance from the edge (px)” in 1. Setup."


def test_default_results_folder_is_next_to_the_recording(tmp_path):
    from napari_eht_vp._napari._runfolder import default_run_folder

    movie = tmp_path / "movie.tif"
    movie.write_bytes(b"")
    assert default_run_folder(str(movie)) == tmp_path / "movie.eht-vp"
    out = default_run_folder(None, "synthetic EHT")  # no file (the sample): the user's results folder
    assert out.parent.name == "eht-vp-results" and out.name == "synthetic_EHT"


def test_reader_opens_avi_and_frame_folder(tmp_path, textured_movie):
    import cv2

    frames, _ = textured_movie
    f8 = (frames / 65535 * 255).astype(np.uint8)
    avi = tmp_path / "movie.avi"
    vw = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (f8.shape[2], f8.shape[1]), isColor=False)
    for fr in f8:
        vw.write(fr)
    vw.release()
    reader = get_reader(str(avi))
    assert reader is not None
    [(data, kwargs, kind)] = reader(str(avi))
    assert kind == "image" and data.shape == frames.shape
    assert kwargs["metadata"]["eht_vp"]["fps"] == pytest.approx(30.0)
    folder = tmp_path / "frames"
    folder.mkdir()
    import tifffile

    for i, fr in enumerate(frames):
        tifffile.imwrite(folder / f"frame_{i:03d}.tif", fr)
    reader = get_reader(str(folder))
    [(data, kwargs, kind)] = reader(str(folder))
    assert data.shape == frames.shape
    np.testing.assert_array_equal(np.asarray(data[4]), frames[4])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert get_reader(str(empty)) is None


def test_beat_table_says_why_a_rate_is_empty(qtbot):
    """A lone beat has no beat-to-beat interval: its rate cell says so (it was blank, with no
    reason anywhere in the table); the first of several beats carries its note as tooltip."""
    from napari_eht_vp._napari.widgets.plots import PlotDock
    from napari_eht_vp.core.beats import detect_beats
    from napari_eht_vp.core.twitch import HillTwitch

    fps = 50.0
    t = np.arange(100) / fps
    w = PlotDock()
    qtbot.addWidget(w)
    headers = lambda: [w.table.horizontalHeaderItem(j).text() for j in range(w.table.columnCount())]  # noqa: E731
    for rate, n in ((0.4, 1), (1.0, 2)):
        f = HillTwitch(rate_hz=rate, onset_s=0.3, decay_s=0.1, peak_kPa=10.0).tension_kPa(t)
        res = detect_beats(f, fps, name="force_uN", unit="uN", warn=False)
        assert res.n_beats == n
        w.fill_table({k: [b[k] for b in res.beats] for k in res.beats[0]})
        cell = w.table.item(0, headers().index("rate\n(beats/min)"))
        if n == 1:
            assert cell.text() == "–" and "only one beat" in cell.toolTip()
        else:
            assert float(cell.text()) == pytest.approx(60.0, rel=0.01) and "first beat" in cell.toolTip()
