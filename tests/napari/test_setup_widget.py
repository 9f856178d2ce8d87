"""Setup widget: metadata, pillars, ROI, grid generation in a worker."""

import numpy as np
import pytest

from napari_eht_vp._napari import _layers as L


@pytest.fixture
def viewer_with_movie(make_napari_viewer, textured_movie):
    from napari_eht_vp.core.video import Video

    frames, _ = textured_movie
    viewer = make_napari_viewer()
    data, kwargs, _ = L.video_layer_data(Video.from_array(frames, fps=50.0, pixel_size_um=2.0), name="movie")
    viewer.add_image(data, **kwargs)
    return viewer


def test_params_form_round_trip(qtbot):
    from napari_eht_vp._napari.widgets._forms import ParamsForm
    from napari_eht_vp.core.particles import GridParams

    form = ParamsForm(GridParams())
    qtbot.addWidget(form)
    assert form.value() == GridParams()
    form.widget("rows").value = 7
    form.widget("cols").value = 11
    form.field("spacing_um").none_box.value = False
    form.widget("spacing_um").value = 12.5
    form.widget("inset_px").value = 3.0
    assert form.value() == GridParams(rows=7, cols=11, spacing_um=12.5, inset_px=3.0)
    form.set_value(GridParams(rows=2, cols=3))
    assert form.value() == GridParams(rows=2, cols=3)


def test_setup_prefills_metadata_and_rescales(viewer_with_movie, qtbot):
    from napari_eht_vp._napari.widgets.setup import SetupWidget

    viewer = viewer_with_movie
    w = SetupWidget(viewer)
    qtbot.addWidget(w)
    assert w.physical() == (50.0, 2.0)
    w.set_pillars({"left": [[40, 5]], "right": [[40, 115]]})
    w.pixel_size.setValue(2.5)
    w.pillar_form.field("stiffness_uN_per_um").set(1.5)
    w.apply_metadata()
    img = viewer.layers["movie"]
    assert L.eht_meta(img.metadata)["pixel_size_um"] == 2.5
    assert L.eht_meta(img.metadata)["pillar_stiffness_uN_per_um"] == [1.5, 1.5]
    assert w.pillar_params().left == [[40.0, 5.0]]
    np.testing.assert_allclose(img.scale, (1, 2.5, 2.5))
    np.testing.assert_allclose(viewer.layers["pillars"].scale, (2.5, 2.5))


def test_setup_generates_grid_in_worker_and_keeps_edits(viewer_with_movie, qtbot):
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.particles import GridParams

    viewer = viewer_with_movie
    w = SetupWidget(viewer)
    qtbot.addWidget(w)
    w.set_pillars({"left": [[40, 5]], "right": [[40, 115]]})
    w.set_roi([[20, 15], [20, 105], [60, 105], [60, 15]])
    w.grid_form.set_value(GridParams(rows=3, cols=6, inset_px=4))
    w.generate_grid()
    assert w.runner.wait() == "done", w.runner.status.text()
    layer = viewer.layers["virtual particles"]
    assert len(layer.data) == 18
    assert L.role_of(layer) == "particles"
    pos, ids, row, col = w.particles()
    assert set(row) == {0, 1, 2} and set(col) == set(range(6))
    assert np.all((pos[:, 0] > 20) & (pos[:, 0] < 60) & (pos[:, 1] > 15) & (pos[:, 1] < 105))
    # the user adds a point by hand: it gets a new id and row = col = -1
    layer.add([[30.0, 50.0]])
    pos, ids, row, col = w.particles()
    assert len(ids) == 19 and len(set(ids)) == 19 and row[-1] == -1


def test_setup_reports_missing_roi(viewer_with_movie, qtbot):
    from napari_eht_vp._napari.widgets.setup import SetupWidget

    w = SetupWidget(viewer_with_movie)
    qtbot.addWidget(w)
    assert w.generate_grid() is None
    assert "ROI" in w.status.text() and w.status.kind == "error"


def test_session_save_load_round_trip(viewer_with_movie, qtbot, tmp_path):
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.particles import GridParams
    from napari_eht_vp.core.session import Session

    viewer = viewer_with_movie
    w = SetupWidget(viewer)
    qtbot.addWidget(w)
    w.set_pillars({"left": [[40, 5]], "right": [[41, 115]]})
    w.set_roi([[20, 15], [20, 105], [60, 105], [60, 15]])
    w.grid_form.set_value(GridParams(rows=2, cols=4, inset_px=4))
    w.set_particles(([[30.0, 40.0], [35.5, 60.25], [50.0, 80.0]], [0, 1, 9], [0, 0, -1], [0, 1, -1]))
    w.pillar_form.field("stiffness_uN_per_um").set(2.677)
    from napari_eht_vp.core.particles import ParticleGrid

    grid = w.state()["particles"]  # the widget's state holds the one particle representation
    assert isinstance(grid, ParticleGrid) and grid.track_id.tolist() == [0, 1, 9] and grid.row.tolist() == [0, 0, -1]
    path = w.save_session(tmp_path / "s.json")
    s = Session.load(path)
    assert s.fps == 50.0 and s.pixel_size_um == 2.0
    assert s.grid == GridParams(rows=2, cols=4, inset_px=4)
    assert s.pillars.left == [[40.0, 5.0]] and s.pillars.stiffness_uN_per_um == pytest.approx(2.677)
    assert s.particles.track_id.tolist() == [0, 1, 9]
    np.testing.assert_allclose(s.roi, [[20, 15], [20, 105], [60, 105], [60, 15]])

    # a fresh widget on a viewer without plugin layers restores everything
    for name in ("virtual particles", "pillars", "ROI"):
        viewer.layers.remove(name)
    w2 = SetupWidget(viewer)
    qtbot.addWidget(w2)
    w2.load_session(path)
    pos, ids, row, col = w2.particles()
    np.testing.assert_allclose(pos, [[30.0, 40.0], [35.5, 60.25], [50.0, 80.0]])
    np.testing.assert_array_equal(ids, [0, 1, 9])
    assert w2.pillars() == {"left": [[40.0, 5.0]], "right": [[41.0, 115.0]]}
    assert w2.pillar_stiffness() == pytest.approx((2.677, 2.677))
    np.testing.assert_allclose(w2.roi(), s.roi)


def test_session_with_a_moved_recording_keeps_the_error_and_offers_to_locate_it(viewer_with_movie, qtbot,
                                                                               tmp_path, textured_movie):
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp.core.session import Session
    from napari_eht_vp.core.video import write_tiff

    frames, _ = textured_movie
    movie = write_tiff(tmp_path / "elsewhere.tif", frames, 50.0, 2.0)
    path = Session(video=str(tmp_path / "gone" / "movie.tif"), roi=[[20, 15], [20, 105], [60, 105], [60, 15]]).save(
        tmp_path / "s.json")
    w = SetupWidget(viewer_with_movie)
    qtbot.addWidget(w)
    assert w.load_session(path) is None
    assert w.status.kind == "error" and "not found" in w.status.text()
    assert w.locate_button.isVisibleTo(w)
    qtbot.wait(50)
    assert w.status.kind == "error"  # not overwritten by a success message
    state = w.locate_recording(movie)
    assert state is not None and not w.locate_button.isVisibleTo(w)
    assert L.eht_meta(w.image_layer().metadata)["path"] == str(movie)
    np.testing.assert_allclose(w.roi(), [[20, 15], [20, 105], [60, 105], [60, 15]])


def test_track_without_fps_names_the_setup_field(make_napari_viewer, qtbot, textured_movie):
    from napari_eht_vp._napari.widgets.track import TrackWidget
    from napari_eht_vp.core.video import Video

    frames, _ = textured_movie
    viewer = make_napari_viewer()
    viewer.add_image(frames, name="no metadata")
    data, kwargs, _ = L.particles_layer_data([[30, 40], [40, 60]], [0, 1], [0, 0], [0, 1])
    viewer.add_points(data, **kwargs)
    w = TrackWidget(viewer)
    qtbot.addWidget(w)
    w.run()
    assert w.runner.last_state == "error"
    text = w.runner.status.text()
    assert "frame rate" in text and "1. Setup" in text and "--fps" not in text
    assert "VP tracks" not in viewer.layers
    # a recording whose file stores 50 fps, with the field cleared by the user: the message says so
    data, kwargs, _ = L.video_layer_data(Video.from_array(frames, fps=50.0, pixel_size_um=2.0), name="movie")
    kwargs["metadata"] = L.with_meta(kwargs["metadata"], fps=None)
    viewer.add_image(data, **kwargs)
    w.image_picker.set_layer(viewer.layers["movie"])
    w.run()
    assert "frame rate is empty" in w.runner.status.text() and "50 frames/s" in w.runner.status.text()


def test_a_multi_channel_z_stack_gets_a_channel_and_z_plane_choice(make_napari_viewer, qtbot, tmp_path):
    """A 5-D TIFF (T, Z, C, Y, X) opens at channel 0 / z-plane 0 with the two fields shown in
    1. Setup; picking channel 2, z-plane 1 shows those frames, and the session (file and Track's)
    carries the choice like eht-vp track --channel 2 --z 1; a plain stack shows no fields."""
    import tifffile

    from napari_eht_vp._napari.reader import get_reader
    from napari_eht_vp._napari.widgets.setup import SetupWidget
    from napari_eht_vp._napari.widgets.track import TrackWidget
    from napari_eht_vp.core.session import Session

    rng = np.random.default_rng(1)
    stack = rng.integers(0, 200, (5, 2, 3, 24, 32)).astype(np.uint8)  # T, Z, C, Y, X: every plane differs
    path = tmp_path / "stack.tif"
    tifffile.imwrite(path, stack, imagej=True, metadata={"axes": "TZCYX", "finterval": 0.02})
    viewer = make_napari_viewer()
    w = SetupWidget(viewer)
    qtbot.addWidget(w)
    for data, kwargs, kind in get_reader(str(path))(str(path)):
        getattr(viewer, f"add_{kind}")(data, **kwargs)
    img = viewer.layers["stack"]
    np.testing.assert_array_equal(np.asarray(img.data[:]), stack[:, 0, 0])
    assert not w.planes_box.isHidden() and not w.plane_spins["channel"].isHidden()
    assert (w.plane_spins["channel"].maximum(), w.plane_spins["z"].maximum()) == (2, 1)
    w.plane_spins["channel"].setValue(2)
    w.plane_spins["z"].setValue(1)
    np.testing.assert_array_equal(np.asarray(img.data[:]), stack[:, 1, 2])
    s = w.session()
    assert (s.channel, s.z) == (2, 1)
    w.pixel_size.setValue(1.5)
    w.apply_metadata()
    t = TrackWidget(viewer)
    qtbot.addWidget(t)
    assert (t.session().channel, t.session().z) == (2, 1)
    # the saved session reopens the same plane in a fresh viewer
    w.save_session(tmp_path / "s.json")
    assert (Session.load(tmp_path / "s.json").channel, Session.load(tmp_path / "s.json").z) == (2, 1)
    viewer2 = make_napari_viewer()
    w2 = SetupWidget(viewer2)
    qtbot.addWidget(w2)
    w2.load_session(tmp_path / "s.json")
    np.testing.assert_array_equal(np.asarray(w2.image_layer().data[:]), stack[:, 1, 2])
    assert w2.plane_spins["channel"].value() == 2 and w2.plane_spins["z"].value() == 1
    # a results folder whose session.json names the plane reopens the recording at that plane
    from napari_eht_vp._napari._runfolder import run_folder_layers
    from napari_eht_vp.core.rundir import make_summary, write_run
    from napari_eht_vp.core.tracks import Tracks

    pos = np.tile([[[10.0, 10.0]]], (5, 1, 1))
    tr = Tracks(positions_px=pos, track_id=np.array([1]), row=np.array([0]), col=np.array([0]), fps=50.0,
                pixel_size_um=1.5, axis_yx=[0.0, 1.0], reference_frame=0, quality=np.ones(1))
    run = write_run(tmp_path / "run", tr, None, make_summary("track", fps=50.0, pixel_size_um=1.5),
                    extra=lambda folder: s.save(folder / "session.json", folder=folder))
    (data, kwargs, _), *_ = run_folder_layers(run)
    np.testing.assert_array_equal(np.asarray(data[:]), stack[:, 1, 2])
    assert L.chosen_planes(kwargs["metadata"]) == {"channel": 2, "z": 1}
    # a plain (T, Y, X) stack: no fields
    tifffile.imwrite(tmp_path / "plain.tif", stack[:, 0, 0], imagej=True, metadata={"axes": "TYX"})
    for data, kwargs, kind in get_reader(str(tmp_path / "plain.tif"))(str(tmp_path / "plain.tif")):
        layer = getattr(viewer2, f"add_{kind}")(data, **kwargs)
    w2.image_picker.set_layer(layer)
    assert w2.planes_box.isHidden() and w2.session().channel is None


def test_every_flow_solver_setting_has_a_tooltip(make_napari_viewer, qtbot):
    """2. Track's flow form: every field of the folded TV-L1 / DIS / Farnebäck sections says what it
    does (the DIS refinement weights share one typeless docstring entry, 'a, b, c')."""
    from napari_eht_vp._napari.widgets.track import TrackWidget

    w = TrackWidget(make_napari_viewer())
    qtbot.addWidget(w)
    forms = [("flow", w.flow_form), *((name, sub) for name, sub in w.flow_form.subforms.items())]
    assert {"tvl1", "dis", "farneback"} <= {n for n, _ in forms}
    missing = [f"{n}.{k}" for n, form in forms for k, fld in form.fields.items() if not fld.widget.tooltip]
    assert not missing
    tip = w.flow_form.subforms["dis"].fields["variational_refinement_delta"].widget.tooltip
    assert "colour-constancy" in tip
