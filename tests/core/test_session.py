"""Session file (core/session.py): round trip, atomic save, clear errors."""

import json

import numpy as np
import pytest

from napari_eht_vp.core.errors import InputError
from napari_eht_vp.core.flow import FlowParams
from napari_eht_vp.core.particles import GridParams
from napari_eht_vp.core.pillars import PillarParams
from napari_eht_vp.core.session import SESSION_VERSION, Session


def _session(tmp_path):
    s = Session(video=str(tmp_path / "movie.tif"), fps=30.0, pixel_size_um=4.0,
                roi=[[10.0, 20.0], [10.0, 200.0], [80.0, 200.0], [80.0, 20.0]],
                grid=GridParams(rows=4, cols=12, inset_px=3.0),
                pillars=PillarParams(left=[[45.0, 10.0]], right=[[45.0, 210.0], [47.0, 212.0]],
                                     stiffness_uN_per_um=2.677, method="template", radius_px=12.0),
                flow=FlowParams(method="dis", reference_frame=3),
                model={"E_kPa": 9.0, "effects": {"activation_delay": {"slowness_ms_per_mm": 2.0}}})
    s.set_particles([[20.0, 30.0], [30.5, 40.25]], track_id=[7, 9], row=[0, 1], col=[2, -1])
    return s


def test_round_trip(tmp_path):
    s = _session(tmp_path)
    path = s.save(tmp_path / "session.json")
    d = json.loads(path.read_text())
    assert d["version"] == SESSION_VERSION and d["format"] == "napari-eht-vp session"
    assert d["video_relative"] == "movie.tif"  # stored relative to the session file
    assert d["video"] == str((tmp_path / "movie.tif").resolve())  # and absolute (issue 12)
    assert d["flow"]["tvl1"]["lambda"] == pytest.approx(0.1)
    s2 = Session.load(path)
    assert s2.video == str((tmp_path / "movie.tif").resolve())
    assert s2.fps == 30.0 and s2.pixel_size_um == 4.0
    assert s2.grid == s.grid and s2.pillars == s.pillars
    assert s2.flow.method == "dis" and s2.flow.reference_frame == 3
    assert s2.model == s.model
    assert s2.particles == s.particles
    np.testing.assert_allclose(s2.roi, s.roi)
    assert not list(tmp_path.glob(".session.json.*"))  # no temporary file left


def test_defaults_round_trip(tmp_path):
    p = Session().save(tmp_path / "s.json")
    s = Session.load(p)
    assert s.grid == GridParams() and s.pillars == PillarParams() and s.flow.method == "tvl1"


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        Session.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not a valid JSON"):
        Session.load(tmp_path / "bad.json")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="JSON object"):
        Session.load(tmp_path / "list.json")
    (tmp_path / "future.json").write_text(json.dumps({"format": "napari-eht-vp session", "version": 99}))
    with pytest.raises(InputError, match="version 99"):
        Session.load(tmp_path / "future.json")
    (tmp_path / "unknown.json").write_text(json.dumps({"version": 1, "colour": "red"}))
    with pytest.raises(InputError, match="colour"):
        Session.load(tmp_path / "unknown.json")
    (tmp_path / "fps.json").write_text(json.dumps({"version": 1, "fps": -3}))
    with pytest.raises(InputError, match="fps"):
        Session.load(tmp_path / "fps.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(InputError, match="not a napari-eht-vp session"):
        Session.load(tmp_path / "other.json")


def test_duplicate_particle_ids_rejected():
    with pytest.raises(InputError, match="unique"):
        Session().set_particles([[1, 2], [3, 4]], track_id=[1, 1])


def test_model_is_model_params_and_round_trips_complete(tmp_path):
    from napari_eht_vp.core.model import ModelParams

    s = _session(tmp_path)
    assert isinstance(s.model, ModelParams) and s.model.E_kPa == 9.0
    assert s.model.effects == {"activation_delay": {"slowness_ms_per_mm": 2.0}}
    d = json.loads(s.save(tmp_path / "session.json").read_text())
    assert d["model"] == s.model.to_dict()  # written complete
    assert d["model"]["thickness_um"] == ModelParams().thickness_um and d["model"]["E_kPa"] == 9.0
    s2 = Session.load(tmp_path / "session.json")
    assert isinstance(s2.model, ModelParams) and s2.model == s.model
    assert Session().model is None and Session(model=s.model).model is s.model


def test_old_session_with_a_partial_model_dict_still_loads(tmp_path):
    """Session files written before ``model`` was typed stored any JSON object "as is"."""
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.twitch import HillTwitch

    old = {"format": "napari-eht-vp session", "version": 2, "video": None, "fps": 30.0,
           "model": {"E_kPa": 7.5, "twitch": {"peak_kPa": 3.0, "rate_hz": 1.2},
                     "effects": {"pillar_asymmetry": {"stiffness_ratio_right_left": 1.5}}}}
    (tmp_path / "old.json").write_text(json.dumps(old))
    s = Session.load(tmp_path / "old.json")
    m = s.model
    assert isinstance(m, ModelParams) and isinstance(m.twitch, HillTwitch)
    assert m.E_kPa == 7.5 and m.twitch.peak_kPa == 3.0 and m.twitch.rate_hz == 1.2
    assert m.twitch.decay_s == HillTwitch().decay_s  # the fields not given take their defaults
    assert m.thickness_um == ModelParams().thickness_um and m.integrator == "implicit"
    assert m.effects["pillar_asymmetry"]["stiffness_ratio_right_left"] == 1.5
    # a version-1 file (no format key) too
    (tmp_path / "v1.json").write_text(json.dumps({"version": 1, "model": {"gamma_uN_s_per_um": 0.02}}))
    assert Session.load(tmp_path / "v1.json").model == ModelParams(gamma_uN_s_per_um=0.02)
    # and the re-saved file holds the complete model
    d = json.loads(s.save(tmp_path / "new.json").read_text())
    assert d["model"] == m.to_dict() and "decay_s" in d["model"]["twitch"]


def test_bad_model_entries_are_refused_with_the_parameter(tmp_path):
    for model, word, param in (({"E_kPa": -2.0}, "E_kPa", "model.E_kPa"),
                               ({"stiffness": 3.0}, "stiffness", "model.stiffness"),
                               ([1, 2], "JSON object", "model")):
        (tmp_path / "m.json").write_text(json.dumps({"version": 2, "model": model}))
        with pytest.raises(InputError, match=word) as e:
            Session.load(tmp_path / "m.json")
        assert e.value.param == param and "m.json" in str(e.value)


def test_model_params_takes_the_pillar_stiffness_from_pillars():
    from napari_eht_vp.core.model import ModelParams

    assert Session().model_params() == ModelParams()
    s = Session(model={"E_kPa": 9.0, "pillar_k_uN_per_um": 5.0},
                pillars=PillarParams(stiffness_uN_per_um=1.7, stiffness_right_uN_per_um=2.0))
    mp = s.model_params()
    assert (mp.E_kPa, mp.pillar_k_uN_per_um, mp.pillar_k_right_uN_per_um) == (9.0, 1.7, 2.0)
    assert s.model.pillar_k_uN_per_um == 5.0  # the stored model is not changed
    mp = Session(model={"pillar_k_right_uN_per_um": 3.0}, pillars=PillarParams(stiffness_uN_per_um=1.7)).model_params()
    assert (mp.pillar_k_uN_per_um, mp.pillar_k_right) == (1.7, 1.7)  # pillars: the left value for both
    assert Session(model={"pillar_k_uN_per_um": 5.0}).model_params().pillar_k_uN_per_um == 5.0  # no pillar data


def test_fit_and_loop_options_round_trip_complete(tmp_path):
    """Session.fit / Session.diagnose: the user's E prior (and every other fit/loop option) travel
    with the session, written complete like Session.model."""
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions

    s = Session(fit={"E_kPa": 12.0, "E_min_kPa": 2.0, "heldout": "0.25"},
                diagnose=DiagnoseOptions(max_effects=1, alpha=0.01))
    assert s.fit == FitOptions(E_kPa=12.0, E_min_kPa=2.0, heldout=0.25)  # validated (the fraction parsed)
    d = json.loads(s.save(tmp_path / "s.json").read_text())
    assert d["fit"] == s.fit.to_dict() and d["fit"]["max_rows"] == FitOptions().max_rows  # complete
    assert d["diagnose"] == s.diagnose.to_dict() and d["diagnose"]["bic_threshold"] == 10.0
    s2 = Session.load(tmp_path / "s.json")
    assert isinstance(s2.fit, FitOptions) and s2.fit == s.fit and s2.fit.E_prior_kPa == 12.0
    assert isinstance(s2.diagnose, DiagnoseOptions) and s2.diagnose == s.diagnose
    assert Session().fit is None and Session().diagnose is None  # null: the defaults
    assert json.loads(Session().save(tmp_path / "d.json").read_text())["fit"] is None


def test_sessions_without_fit_options_still_load(tmp_path):
    """Files written before Session.fit/diagnose existed (version 1 and 2) load with them null; a
    partial entry takes the defaults for the rest."""
    from napari_eht_vp.core.fit.options import FitOptions

    old = {"format": "napari-eht-vp session", "version": 2, "video": None, "fps": 30.0, "model": {"E_kPa": 7.5}}
    (tmp_path / "old.json").write_text(json.dumps(old))
    s = Session.load(tmp_path / "old.json")
    assert s.fit is None and s.diagnose is None and s.model.E_kPa == 7.5
    (tmp_path / "v1.json").write_text(json.dumps({"version": 1, "fps": 25.0}))
    assert Session.load(tmp_path / "v1.json").fit is None
    (tmp_path / "part.json").write_text(json.dumps({"version": 2, "fit": {"E_kPa": 20.0}}))
    assert Session.load(tmp_path / "part.json").fit == FitOptions(E_kPa=20.0)


def test_bad_fit_and_loop_entries_are_refused_naming_the_field(tmp_path):
    for entry, value, word, param in (("fit", {"E_kPa": -2.0}, "E_kPa", "fit.E_kPa"),
                                      ("fit", {"E_kPa": 500.0}, "plausible range", "fit.E_kPa"),
                                      ("diagnose", {"alpha": 3.0}, "alpha", "diagnose.alpha"),
                                      ("diagnose", {"max_nfev": 0}, "max_nfev", "diagnose.max_nfev"),
                                      ("fit", {"max_nfev": 0}, "max_nfev", "fit.max_nfev"),
                                      ("fit", "12 kPa", "JSON object", "fit")):
        (tmp_path / "f.json").write_text(json.dumps({"version": 2, entry: value}))
        with pytest.raises(InputError, match=word) as e:
            Session.load(tmp_path / "f.json")
        assert e.value.param == param and "f.json" in str(e.value)


def test_the_loop_of_a_batch_takes_its_options_from_the_run_folders_session(tmp_path):
    """Session.fit_options()/diagnose_options() (defaults when null); eht-vp batch --loop reads
    them from the run folder's session.json, the job's session that eht-vp track wrote there."""
    from napari_eht_vp.core.batch import loop_options
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions

    assert Session().fit_options() == FitOptions() and Session().diagnose_options() == DiagnoseOptions()
    assert loop_options(tmp_path) == (FitOptions(), DiagnoseOptions())  # no session.json: the defaults
    Session(fit={"E_kPa": 12.0}, diagnose={"max_effects": 1}).save(tmp_path / "session.json")
    assert loop_options(tmp_path) == (FitOptions(E_kPa=12.0), DiagnoseOptions(max_effects=1))
