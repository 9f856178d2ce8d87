"""Core text about the core: error/warning classes in errors.py, no CLI flag in core messages,
``param`` on errors, one error type per condition."""

from __future__ import annotations

import ast
import functools
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from napari_eht_vp.core import errors
from napari_eht_vp.core.errors import (EHTError, EHTWarning, InputError, MetadataError, NoStiffnessWarning,
                                       VideoReadError, require_positive, user_message)

CORE = Path(__file__).resolve().parents[2] / "src" / "napari_eht_vp" / "core"
FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")
EXCEPTION_BASES = {"Exception", "ValueError", "TypeError", "RuntimeError", "FloatingPointError", "OSError",
                   "KeyError", "LookupError", "ArithmeticError"}


@functools.lru_cache(maxsize=None)  # parsed once per run (the tests only read the trees)
def _sources() -> tuple:
    return tuple((path, ast.parse(path.read_text(), filename=str(path))) for path in sorted(CORE.rglob("*.py")))


def _base_name(b) -> str:
    return b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", "")


def test_every_warning_and_error_class_is_defined_in_errors_py():
    found, elsewhere = set(), []
    for path, tree in _sources():
        for node in ast.walk(tree):
            if not isinstance(node, ast.ClassDef):
                continue
            bases = {_base_name(b) for b in node.bases}
            if any(b.endswith(("Warning", "Error")) or b in EXCEPTION_BASES for b in bases):
                if path.name == "errors.py" and path.parent == CORE:
                    found.add(node.name)
                else:
                    elsewhere.append(f"{path.relative_to(CORE)}: {node.name}")
    assert elsewhere == [], "define warning/error classes in core/errors.py (re-export them): " + ", ".join(elsewhere)
    assert {"BeatWarning", "NoStiffnessWarning", "RestFrameWarning", "SimulationError"} <= found  # the scan works


def test_warnings_are_reexported_where_they_were():
    from napari_eht_vp.core.beats import BeatWarning
    from napari_eht_vp.core.flow import RestFrameWarning
    from napari_eht_vp.core.model import SimulationError, StabilityWarning
    from napari_eht_vp.core.pillars import NoStiffnessWarning as NSW
    from napari_eht_vp.core.synthetic import AliasingWarning
    from napari_eht_vp.core.video import ColorConversionWarning

    for cls in (BeatWarning, RestFrameWarning, StabilityWarning, NSW, AliasingWarning, ColorConversionWarning):
        assert cls is getattr(errors, cls.__name__) and issubclass(cls, EHTWarning) and issubclass(cls, UserWarning)
    assert issubclass(SimulationError, EHTError) and issubclass(SimulationError, FloatingPointError)


def _docstrings(tree) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            b = node.body
            if b and isinstance(b[0], ast.Expr) and isinstance(b[0].value, ast.Constant):
                out.add(id(b[0].value))
    return out


def test_core_messages_name_no_cli_flag():
    offenders = []
    for path, tree in _sources():
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
                offenders += [f"{path.relative_to(CORE)}:{node.lineno}: {m}" for m in FLAG.findall(node.value)]
    assert offenders == [], ("core messages name the quantity or the Python argument and pass param=...; "
                             "the CLI adds the flag (cli/_errors.py PARAM_FLAGS): " + ", ".join(offenders))
    assert FLAG.findall("pass --fps or --pixel-size, not e-mail--x") == ["--fps", "--pixel-size"]


def test_every_literal_param_has_a_cli_entry():
    from napari_eht_vp.cli._errors import PARAM_FLAGS, PARAMS_WITHOUT_FLAG

    params = set()
    for _path, tree in _sources():
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                for kw in node.keywords:
                    if kw.arg == "param" and isinstance(kw.value, ast.Constant) and isinstance(kw.value.value, str):
                        params.add(kw.value.value)
    assert {"fps", "pixel_size_um", "roi", "video"} <= params  # the scan works
    from napari_eht_vp.core.errors import control_of

    # an own key or the nearest "prefix." key ("model." for "model.dt_s"), as the front ends look them up
    missing = sorted(p for p in params if not control_of({**PARAM_FLAGS, **PARAMS_WITHOUT_FLAG}, p))
    assert missing == [], f"add these params to cli/_errors.py PARAM_FLAGS (or PARAMS_WITHOUT_FLAG): {missing}"


def test_missing_is_metadata_error_invalid_is_input_error():
    with pytest.raises(MetadataError, match="frame rate") as e:
        require_positive(None, param="fps", what="frame rate (frames/s)", needed_by="Tracking")
    assert e.value.param == "fps" and "--" not in str(e.value)
    for bad in (0, -2.0, math.nan, math.inf, "x"):
        with pytest.raises(InputError) as e:
            require_positive(bad, param="fps", what="frame rate (frames/s)", needed_by="Tracking")
        assert e.value.param == "fps"
    assert require_positive(np.float32(2.5), param="fps", what="x", needed_by="y") == 2.5
    # the same condition gives the same type in every stage that needs the frame rate
    from napari_eht_vp.core.beats import detect_beats
    from napari_eht_vp.core.tracks import Tracks

    for call in (lambda fps: detect_beats(np.zeros(50), fps),
                 lambda fps: Tracks(np.zeros((3, 1, 2)), [0], [0], [0], fps=fps, pixel_size_um=1.0)):
        with pytest.raises(MetadataError):
            call(None)
        with pytest.raises(InputError):
            call(-1.0)


def test_user_message_points_at_the_front_ends_control():
    exc = MetadataError("The frame rate is unknown.", param="fps")
    assert user_message(exc, {"fps": ("--fps",)}) == "The frame rate is unknown. Use --fps."
    assert user_message(exc, {"fps": "the frame rate field"}, "Set {}.") == "The frame rate is unknown. Set the frame rate field."
    assert user_message(exc, {"roi": "--roi"}) == "The frame rate is unknown."  # no control for this param
    assert user_message(InputError("Bad."), {"fps": "--fps"}) == "Bad."  # no param
    both = VideoReadError("a.tif", "a 5-D stack.", "Pick channel= and z=.", param=("channel", "z"))
    assert both.param == ("channel", "z") and str(both) == "a.tif: a 5-D stack. Pick channel= and z=."
    assert user_message(both, {"channel": "--channel", "z": ("--z",)}).endswith("Use --channel / --z.")
    assert user_message(both, {"z": "--z"}).endswith("Pick channel= and z=. Use --z.")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        warnings.warn(NoStiffnessWarning("No stiffness.", param="pillars.stiffness_uN_per_um"))
    assert user_message(w[0].message, {"pillars.stiffness_uN_per_um": "--pillar-stiffness"}).endswith(
        "Use --pillar-stiffness.")
