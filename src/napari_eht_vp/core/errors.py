"""Exception and warning types of napari-eht-vp (all of them live here).

Every error a user can cause (bad file, bad ROI, missing metadata, ...) is raised as a
subclass of :class:`EHTError`, with a message that names the problem and how to fix it in the
terms of the core (the quantity, or the Python argument), never in those of one front end.
``param`` names the input concerned — the argument or ``Params`` field a script passes
(``"fps"``, ``"pixel_size_um"``, ``"roi"``, ``"grid.rows"``, ...; a tuple when several are) — so that each front end
points at its own control: the CLI at a flag (``cli/_errors.py``), the napari widgets at a field,
both through :func:`user_message`.

One error type per condition: a physical quantity that is needed but unknown is a
:class:`MetadataError`; a value that is given but invalid is an :class:`InputError`
(:func:`require_positive` decides between the two).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

__all__ = [
    "EHTError", "VideoReadError", "MissingExtraError", "MetadataError", "InputError", "IncompleteOutputError",
    "SimulationError",
    "EHTWarning", "BeatWarning", "AliasingWarning", "StabilityWarning", "RestFrameWarning",
    "NoStiffnessWarning", "ColorConversionWarning", "TimeAxisWarning", "ShortReadWarning", "DataWarning",
    "PillarEdgeWarning", "require_positive", "user_message", "control_of",
]


class EHTError(Exception):
    """Base class for all errors raised deliberately by napari-eht-vp.

    ``param`` (keyword only): the input the error concerns (see the module docstring), or None.
    """

    def __init__(self, *args, param: str | tuple[str, ...] | None = None):
        super().__init__(*args)
        self.param = param


class VideoReadError(EHTError):
    """A recording could not be read (unknown format, corrupt, wrong shape, too few frames)."""

    def __init__(self, path, problem: str, fix: str | None = None, *, param: str | tuple[str, ...] | None = None):
        self.path = str(path)
        self.problem = problem
        self.fix = fix
        msg = f"{self.path}: {problem}"
        if fix:
            msg += f" {fix}"
        super().__init__(msg, param=param)


class MissingExtraError(VideoReadError):
    """A recording format needs an optional reader library that is not installed.

    ``extra``: the name of the package's optional extra that installs it
    (``pip install "napari-eht-vp[extra]"``); ``module``: the library that is missing.
    """

    def __init__(self, path, what: str, module: str, extra: str):
        self.extra = extra
        self.module = module
        super().__init__(path, f"reading {what} files needs the optional reader library '{module}', which is not "
                         "installed.", f'Install it with: pip install "napari-eht-vp[{extra}]"')


class MetadataError(EHTError):
    """A physical quantity (fps, pixel size, stiffness) is needed but unknown."""


class InputError(EHTError, ValueError):
    """User-supplied geometry or parameters are invalid (ROI, grid, pillar points, ...)."""


class IncompleteOutputError(InputError):
    """An output folder whose files do not belong together (interrupted write, mixed runs)."""


class SimulationError(EHTError, FloatingPointError):
    """The integrator could not advance (Newton failed even after step halving).

    Also a :class:`FloatingPointError`, so fitters can treat a diverging trial point as invalid.
    """


# -- warnings ---------------------------------------------------------------------------------

class EHTWarning(UserWarning):
    """Base class of the warnings of napari-eht-vp (filter them all with this class).

    Like :class:`EHTError` it may carry ``param`` (keyword only); warn with an instance:
    ``warnings.warn(NoStiffnessWarning(msg, param="..."))``.
    """

    def __init__(self, *args, param: str | None = None):
        super().__init__(*args)
        self.param = param


class BeatWarning(EHTWarning):
    """Fewer than two complete beats: rate and mean metrics are unreliable."""


class AliasingWarning(EHTWarning):
    """Synthetic-scene settings that put power near the Nyquist frequency (aliasing)."""


class StabilityWarning(EHTWarning):
    """The explicit Euler step is close to its stability limit."""


class RestFrameWarning(EHTWarning):
    """The recording does not start at rest (frame 0 is moving or displaced from rest)."""


class NoStiffnessWarning(EHTWarning):
    """No pillar stiffness known: only deflections are reported."""


class ColorConversionWarning(EHTWarning):
    """Colour (RGB/RGBA) frames were converted to gray."""


class TimeAxisWarning(EHTWarning):
    """A stack without a labelled time axis was read as a time series."""


class ShortReadWarning(EHTWarning):
    """Fewer frames could be decoded than the file announces (truncated file)."""


class DataWarning(EHTWarning):
    """The data do not support a confident result (bad frames, motion within noise, doubtful
    particles, implausible metadata); the same text is stored in ``summary["warnings"]``."""


class PillarEdgeWarning(EHTWarning):
    """No pillar-top edge was found around a given point: the point is used as the disc centre."""


# -- helpers ----------------------------------------------------------------------------------

def require_positive(value, *, param: str, what: str, needed_by: str) -> float:
    """``value`` as a float if it is a finite number > 0.

    Raises :class:`MetadataError` (``param=param``) when it is None (unknown), and
    :class:`InputError` when it is given but not a finite positive number. ``what`` names the
    quantity with its unit (``"frame rate (frames/s)"``), ``needed_by`` the step that needs it.
    """
    if value is None:
        raise MetadataError(f"{needed_by} needs the {what}, which is unknown; give {param} "
                            "(or set it in the session).", param=param)
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{needed_by} needs a positive {what}, got {value!r}; give a number > 0 as {param}.",
                         param=param)
    return v


def control_of(controls: Mapping, param: str):
    """``controls[param]``, else the entry of its nearest ``"prefix."`` key (see :func:`user_message`);
    ``()`` when there is none."""
    if param in controls:
        return controls[param]
    parts = str(param).split(".")
    for i in range(len(parts) - 1, 0, -1):
        key = ".".join(parts[:i]) + "."
        if key in controls:
            return controls[key]
    return ()


def user_message(exc, controls: Mapping[str, str | Sequence[str]] | None = None, template: str = "Use {}.") -> str:
    """The message of an error or warning, followed by the front end's control for its ``param``.

    ``controls`` maps a ``param`` (each, for a tuple) to the control(s) of one front end (CLI flags, GUI field
    labels); a key ending in ``"."`` (``"model."``) stands for every param below it without a key of
    its own (``"model.E_kPa"``, the nearest such key first). ``template`` words the pointer (``"Use {}."``,
    ``"Set the field {}."``). Without a ``param``, or one the front end has no control for, the message
    is returned unchanged.
    """
    msg = str(exc)
    param = getattr(exc, "param", None)
    if not controls or param is None:
        return msg
    names = []
    for p in (param,) if isinstance(param, str) else param:
        c = control_of(controls, p)
        names += [c] if isinstance(c, str) else list(c)
    if not names:
        return msg
    return f"{msg} {template.format(' / '.join(dict.fromkeys(names)))}"
