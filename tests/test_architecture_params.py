"""Every validation error of a ``Params`` class names the parameter it concerns (``param=``), and
that parameter reaches a front end: a flag in the CLI's one table (cli/_errors.py) or an entry
saying why no flag sets it (issue 11 point 5).

The invalid values are made from each field's own description, not listed per field: a value
outside its ``ui`` limits, NaN for a number, a word that is not one of its choices.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math
import pkgutil
import typing
import warnings

import pytest

import napari_eht_vp.core as core
from napari_eht_vp.cli._errors import PARAM_FLAGS, PARAMS_WITHOUT_FLAG, cli_message, command_flags
from napari_eht_vp.core.errors import EHTError, InputError, control_of, user_message
from napari_eht_vp.core.params import Params

#: classes that have no valid default: a valid instance's fields
VALID = {"TraceTwitch": {"time_s": [0.0, 1.0], "tension_kPa_values": [0.0, 1.0]}}
#: classes whose fields are all lists (nothing to probe from the field descriptions)
NO_PROBES = {"TraceTwitch"}


@functools.lru_cache(maxsize=None)
def _params_classes() -> tuple:
    for m in pkgutil.walk_packages(core.__path__, core.__name__ + "."):
        importlib.import_module(m.name)

    def subclasses(c):
        for s in c.__subclasses__():
            yield s
            yield from subclasses(s)

    ours = {c for c in subclasses(Params) if c.__module__.startswith(core.__name__ + ".")}  # not the tests' own
    return tuple(sorted(ours, key=lambda c: (c.__module__, c.__name__)))


def _is_number(hint) -> bool:
    """Whether a type hint admits a number (``float``, ``int | None``, ...; not bool)."""
    args = typing.get_args(hint) or (hint,)
    return any(a in (int, float) for a in args)


def _probes(cls, f: dataclasses.Field) -> list:
    """Invalid-looking values of field ``f`` from its description (``ui`` limits, type, default)."""
    md, out = f.metadata, []
    if "choices" in md:
        out.append("not-a-choice")
    if "min" in md:
        out.append(md["min"] - 1.0 - abs(md["min"]) * 10)
    if "max" in md:
        out.append(md["max"] * 10 + 1000.0)
    number = (isinstance(f.default, (int, float)) and not isinstance(f.default, bool)) or \
        _is_number(typing.get_type_hints(cls).get(f.name))
    if "min" in md or "max" in md or number:
        out.append(math.nan)
    return out


def _build(cls, **changes):
    obj = cls(**{**VALID.get(cls.__name__, {}), **changes})
    if callable(getattr(obj, "validate", None)):
        obj.validate()  # GridParams and PillarParams check when used
    return obj


def _flag_or_reason(param: str):
    return control_of({**PARAM_FLAGS, **PARAMS_WITHOUT_FLAG}, param)


@functools.lru_cache(maxsize=None)
def _errors() -> tuple:
    """(class, field, value, the error raised) for every probe that was refused."""
    out = []
    for cls in _params_classes():
        _build(cls)  # the defaults are valid
        for f in dataclasses.fields(cls):
            for value in _probes(cls, f):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    try:
                        _build(cls, **{f.name: value})
                    except EHTError as exc:
                        out.append((cls.__name__, f.name, value, exc))
                    except Exception as exc:  # noqa: BLE001 - a raw TypeError/ValueError is a defect
                        out.append((cls.__name__, f.name, value, exc))
    return tuple(out)


def test_the_probes_cover_every_params_class():
    names = {c.__name__ for c in _params_classes()}
    assert {"ModelParams", "SyntheticParams", "HimcesSettings", "MovieParams", "HillTwitch", "GridParams",
            "PillarParams", "FlowParams", "TVL1Params", "BeatParams", "FitOptions", "DiagnoseOptions",
            "Session"} <= names
    refused = {c for c, *_ in _errors()}
    assert refused == names - NO_PROBES, f"no invalid value found for {sorted(names - NO_PROBES - refused)}"
    assert len(_errors()) >= 150


def test_every_refused_value_raises_an_eht_error_naming_its_field():
    bad = []
    for cls, name, value, exc in _errors():
        where = f"{cls}.{name}={value!r}"
        if not isinstance(exc, EHTError):
            bad.append(f"{where}: {type(exc).__name__} instead of an InputError ({exc})")
            continue
        params = (exc.param,) if isinstance(exc.param, str) else tuple(exc.param or ())
        if not params:
            bad.append(f"{where}: no param= ({exc})")
        elif not any(p.rpartition(".")[2] == name for p in params):
            bad.append(f"{where}: param={exc.param!r} does not name the field")
    assert bad == [], "validation errors must carry param=cls.param_of(field):\n" + "\n".join(bad)


def test_every_param_of_a_validation_error_reaches_a_front_end():
    unmapped = sorted({p for *_, exc in _errors() if isinstance(exc, EHTError)
                       for p in ((exc.param,) if isinstance(exc.param, str) else exc.param or ())
                       if not _flag_or_reason(p)})
    assert unmapped == [], f"add to cli/_errors.py PARAM_FLAGS or PARAMS_WITHOUT_FLAG: {unmapped}"


def test_param_prefix_is_the_session_and_gui_section():
    from napari_eht_vp.core.beats import BeatParams
    from napari_eht_vp.core.flow import FlowParams, TVL1Params
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.particles import GridParams
    from napari_eht_vp.core.pillars import PillarParams
    from napari_eht_vp.core.session import Session
    from napari_eht_vp.core.twitch import HillTwitch

    # the Session's field names (and the GUI's form sections) are the prefixes
    for name, cls in (("grid", GridParams), ("pillars", PillarParams), ("flow", FlowParams),
                      ("beats", BeatParams), ("model", ModelParams)):
        assert cls.param_prefix == name and name in {f.name for f in dataclasses.fields(Session)}
    assert TVL1Params.param_prefix == "flow.tvl1" and HillTwitch.param_prefix == "model.twitch"
    with pytest.raises(InputError) as e:
        ModelParams(E_kPa=-1.0)
    assert e.value.param == "model.E_kPa"
    with pytest.raises(InputError) as e:
        ModelParams.from_dict({"E_kPa": 5.0, "colour": "red"})
    assert e.value.param == "model.colour"  # an unknown key names itself
    with pytest.raises(InputError) as e:
        PillarParams(radius_px=0.5).validate()
    assert e.value.param == "pillars.radius_px"  # core/pillars.py's disc radius (was without param)


def test_fit_and_loop_option_errors_name_their_form():
    """FitOptions and DiagnoseOptions share field names (max_nfev) and live in one GUI step: their
    errors carry "fit.<field>" / "diagnose.<field>" (the Session entry and the GUI form section)."""
    from napari_eht_vp.cli import build_parser
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions
    from napari_eht_vp.core.session import Session

    assert (FitOptions.param_prefix, DiagnoseOptions.param_prefix) == ("fit", "diagnose")
    assert {"fit", "diagnose"} <= {f.name for f in dataclasses.fields(Session)}
    probed = [(cls, name, exc) for cls, name, _, exc in _errors() if cls in ("FitOptions", "DiagnoseOptions")]
    assert len(probed) >= 40 and {c for c, *_ in probed} == {"FitOptions", "DiagnoseOptions"}
    for cls, name, exc in probed:
        prefix = "fit" if cls == "FitOptions" else "diagnose"
        params = (exc.param,) if isinstance(exc.param, str) else tuple(exc.param)
        assert f"{prefix}.{name}" in params, (cls, name, exc.param)
    with pytest.raises(InputError) as fe:
        FitOptions(max_nfev=0)
    with pytest.raises(InputError) as de:
        DiagnoseOptions(max_nfev=0)
    assert (fe.value.param, de.value.param) == ("fit.max_nfev", "diagnose.max_nfev")  # one name, two fields
    with pytest.raises(InputError) as e:
        FitOptions.from_dict({"E_kPa": 5.0, "colour": "red"})
    assert e.value.param == "fit.colour"
    cmds = next(a for a in build_parser()._actions if a.dest == "command").choices
    with pytest.raises(InputError) as e:
        FitOptions(E_kPa=500.0)
    assert cli_message(e.value, cmds["loop"]).endswith("Use --E-kPa / --E-range.")
    assert cli_message(de.value, cmds["loop"]) == str(de.value)  # no flag: only the session file sets it
    with pytest.raises(InputError) as e:
        DiagnoseOptions(bic_threshold=-1.0)
    assert cli_message(e.value, cmds["loop"]).endswith("Use --bic-threshold.")


def test_prefix_keys_of_the_front_end_tables():
    controls = {"model.": ("--params",), "model.twitch.peak_kPa": "--peak", "pillars": "--pillars"}
    assert control_of(controls, "model.E_kPa") == ("--params",)
    assert control_of(controls, "model.twitch.rise_s") == ("--params",)  # the nearest prefix key
    assert control_of(controls, "model.twitch.peak_kPa") == "--peak"  # an own key wins
    assert control_of(controls, "pillars.radius_px") == ()  # "pillars" (the points) is no prefix key
    assert user_message(InputError("Bad E.", param="model.E_kPa"), controls) == "Bad E. Use --params."


def test_the_cli_points_at_the_flag_of_the_running_sub_command():
    from napari_eht_vp.cli import build_parser
    from napari_eht_vp.core.model import ModelParams
    from napari_eht_vp.core.movie import MovieParams
    from napari_eht_vp.core.synthetic import SyntheticParams

    cmds = next(a for a in build_parser()._actions if a.dest == "command").choices

    def refused(make):
        with pytest.raises(InputError) as e:
            make()
        return e.value

    e = refused(lambda: ModelParams(thickness_um=0.0))
    assert cli_message(e, cmds["simulate"]).endswith("Use --params.")
    assert cli_message(e, cmds["track"]) == str(e)  # track has no model parameters
    assert cli_message(refused(lambda: SyntheticParams(noise_sigma=-0.1)), cmds["synth"]).endswith("Use --noise.")
    assert cli_message(refused(lambda: SyntheticParams(rim_width_px=0.0)), cmds["synth"]).endswith("Use --params.")
    assert cli_message(refused(lambda: MovieParams(magnify=0)), cmds["movie"]).endswith("Use --magnify.")
    assert "--" not in str(refused(lambda: MovieParams(scale=100)))  # the core message names no flag
    assert set(command_flags(cmds["simulate"])) >= {"model", "model."}


def test_errors_about_the_roi_grid_and_pillars_name_them(tmp_path):
    """Beyond the Params classes: the geometry a user draws or gives as a file (issue 11 point 5)."""
    import numpy as np

    from napari_eht_vp.cli import build_parser
    from napari_eht_vp.core.inputs import read_pillars_json, read_roi_json
    from napari_eht_vp.core.particles import GridParams, make_grid
    from napari_eht_vp.core.pillars import pillar_stiffness_from_geometry
    from napari_eht_vp.core.roi import as_polygon, check_roi

    def param(make):
        with pytest.raises(InputError) as e:
            make()
        return e.value

    assert param(lambda: as_polygon([[1.0, 2.0]])).param == "roi"
    assert param(lambda: check_roi([[500, 500], [500, 600], [600, 600]], (100, 100))).param == "roi"
    square = np.array([[40.0, 40.0], [40.0, 50.0], [50.0, 50.0], [50.0, 40.0]])
    e = param(lambda: make_grid(square, (0.0, 1.0), GridParams(rows=2, cols=3, inset_px=20.0), shape_yx=(100, 100)))
    assert "roi" in e.param and "grid.inset_px" in e.param
    assert param(lambda: pillar_stiffness_from_geometry(-1.0, 100.0, diameter_um=10.0)).param == "pillars.E_MPa"
    (tmp_path / "roi.json").write_text("[[1, 2], [3]]")
    (tmp_path / "p.json").write_text('{"left": [[1, 2]]}')
    assert param(lambda: read_roi_json(tmp_path / "roi.json")).param == "roi"
    assert param(lambda: read_pillars_json(tmp_path / "p.json")).param == "pillars"
    track = next(a for a in build_parser()._actions if a.dest == "command").choices["track"]
    assert cli_message(param(lambda: as_polygon([[1.0, 2.0]])), track).endswith("Use --roi / --auto-roi.")


def test_every_params_class_round_trips_through_json():
    """One Params object per stage, serialisable to the session file: JSON and back gives it again."""
    import json

    for cls in _params_classes():
        obj = _build(cls)
        text = json.dumps(obj.to_dict())
        assert cls.from_dict(json.loads(text)) == obj, cls.__name__
        with pytest.raises(InputError, match="unknown parameter"):
            cls.from_dict({**json.loads(text), "no_such_field": 1})


def test_model_effect_and_network_refusals_carry_their_param():
    """ModelParams.effects (model/effects.py), the network's inputs (model/network.py) and the
    explicit integrator's step (StabilityWarning): a refused user value names its entry."""
    import numpy as np

    from napari_eht_vp.cli import build_parser
    from napari_eht_vp.core.errors import StabilityWarning
    from napari_eht_vp.core.model import EFFECTS, ModelParams, Network, simulate, stable_dt_explicit

    def refused(make):
        with pytest.raises(InputError) as e:
            make()
        return e.value

    # every scalar effect parameter, probed from its own range: below it, above it, NaN, a word
    n = 0
    for name, spec in EFFECTS.items():
        for p, ps in spec.parameters.items():
            bad = [math.nan, "word"] + ([ps.lower - 1.0] if ps.lower is not None else []) + \
                ([ps.upper + 1.0] if ps.upper is not None else [])
            for v in bad:
                e = refused(lambda: ModelParams(effects={name: {p: v}}))
                assert e.param == f"model.effects.{name}.{p}", (name, p, v, e.param)
                n += 1
        for p in spec.extras:  # generator extras: a value of the wrong kind is an InputError too
            e = refused(lambda: ModelParams(effects={name: {p: "word"}}))
            assert e.param == f"model.effects.{name}.{p}", (name, p, e.param)
            n += 1
    assert n >= 80  # 82 at 2026-12-16: 15 effects
    assert refused(lambda: ModelParams(effects={"no_such_effect": {}})).param == "model.effects.no_such_effect"
    e = refused(lambda: ModelParams(effects={"anisotropy": {"colour": 1.0}}))
    assert e.param == "model.effects.anisotropy.colour"
    assert refused(lambda: ModelParams(effects=[1, 2])).param == "model.effects"
    cmds = next(a for a in build_parser()._actions if a.dest == "command").choices
    assert cli_message(e, cmds["simulate"]).endswith("Use --params.")

    # the network: the particles, the pillars, Network.rectangular's arguments (eht-vp simulate's flags)
    assert refused(lambda: Network.rectangular(0, 3, 100.0, 50.0)).param == ("rows", "cols")
    assert cli_message(refused(lambda: Network.rectangular(0, 3, 100.0, 50.0)),
                       cmds["simulate"]).endswith("Use --rows / --cols.")
    assert refused(lambda: Network.rectangular(2, 3, -1.0, 50.0)).param == ("length_um", "width_um")
    assert refused(lambda: Network.rectangular(2, 3, 100.0, 50.0, pillar_gap_um=50.0)).param == "pillar_gap_um"
    pos = np.array([[0.0, 0.0], [0.0, 10.0], [np.nan, 20.0]])
    grid = dict(row=[0, 0, 0], col=[0, 1, 2], pillar_left_um=(0.0, -10.0), pillar_right_um=(0.0, 30.0))
    assert refused(lambda: Network.from_grid(pos, **grid)).param == "particles"
    assert refused(lambda: Network.from_grid(pos[:2], row=[0, 0], col=[0, 1])).param == "pillars"
    pos[2, 0] = 0.0
    assert refused(lambda: Network.from_grid(pos, **{**grid, "col": [0, 1, 1]})).param == "particles"
    assert refused(lambda: Network.from_grid(pos, **grid, pillar_radius_um=30.0)).param == "pillar_radius_um"
    assert "particles" in refused(lambda: Network.from_grid(pos, **grid, pillar_radius_um=10.5)).param

    # the explicit integrator near its stability limit warns with the step's param
    net = Network.rectangular(2, 3, 200.0, 60.0)
    mp = ModelParams(integrator="explicit")
    dt = 0.9 * stable_dt_explicit(net, mp)
    with pytest.warns(StabilityWarning) as w:
        simulate(net, mp.replace(dt_s=dt), np.arange(3) * dt)
    assert {x.message.param for x in w if isinstance(x.message, StabilityWarning)} == {"model.dt_s"}
    assert refused(lambda: simulate(net, mp.replace(dt_s=3 * dt), np.arange(3) * 3 * dt)).param == \
        ("model.dt_s", "model.integrator")
