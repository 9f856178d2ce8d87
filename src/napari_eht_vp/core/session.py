"""The session file: every input of a tracking run in one JSON document.

Format (``version`` 2)::

    {
      "format": "napari-eht-vp session",
      "version": 2,
      "video": "/data/exp1/movie.tif",      # absolute path of the recording
      "video_relative": "../movie.tif",     # the same, relative to the session file's folder
      "channel": null, "z": null,           # plane of a multi-channel / multi-plane stack
      "time_axis": null,                    # axis letter to read as time (stacks without a T axis)
      "position": null,                     # XY position (ND2) / scene (CZI) of a multi-position file
      "fps": 30.0,                          # frames/s (null: from the file's metadata)
      "pixel_size_um": 4.0,                 # µm/px (null: from the file's metadata)
      "roi": [[y, x], ...],                 # px, polygon around the tissue (null: none yet)
      "grid": {"rows": 5, "cols": 20, "spacing_um": null, "inset_px": 5.0, ...},
      "particles": null | {"positions_px": [[y, x], ...], "track_id": [...], "row": [...], "col": [...],
                           "n_rows": 5, "n_cols": 20, "axis_yx": [0, 1], "params": {...} | null},
      "pillars": {"left": [[y, x]], "right": [[y, x]], "stiffness_uN_per_um": 2.677, ...,
                  "method": "auto", "radius_px": 8.0},
      "flow": {"method": "tvl1", "mode": "reference", "reference_frame": null, ...},
      "beats": {"prominence": null, ...},
      "model": null | {"E_kPa": 10.0, ...}, # ModelParams.to_dict() (null: the defaults)
      "fit": null | {"E_kPa": 12.0, "max_rows": 8, ...},   # FitOptions.to_dict() (null: the defaults)
      "diagnose": null | {"max_effects": 3, ...}         # DiagnoseOptions.to_dict() (null: the defaults)
    }

``particles`` holds the VP positions at rest after manual edits (moved/added/removed
particles) as a :class:`~.particles.ParticleGrid` (``ParticleGrid.to_dict``; files with only
positions, ids, rows and columns are read too); when null the grid is generated from ``roi``
and ``grid``. Saving is atomic.

``model`` is a :class:`~.model.params.ModelParams` (validated when the session is made or
loaded; written complete). Files from before it was typed (any version) may hold only some of
its fields, e.g. ``{"E_kPa": 9.0}``: the others take their defaults. The pillar stiffness has
one home, ``pillars``: :meth:`Session.model_params` gives the model with it filled in.

``fit`` and ``diagnose`` are the options of the base fit and of the closed loop
(:class:`~.fit.options.FitOptions`, :class:`~.fit.options.DiagnoseOptions`: the E prior and
its plausible range, the held-out frames, the acceptance thresholds, ...), stored whole like
``model`` (validated, written complete, null = the defaults; files without them load with
null). ``eht-vp fit/loop --session`` and the GUI's 4. Fit read them; what the report used is
also in report.json's ``options``.

Paths: a relative ``video`` given to the session is relative to the *working directory*;
:meth:`Session.save` stores it absolute plus relative to the session file, so
``eht-vp track --session RUN/session.json`` reproduces the run from any working directory,
and a folder moved together with its recording still finds it. :meth:`Session.load` uses the
relative path when that file exists, else the absolute one. Version-1 files (one ``video``
key, relative to the session file) are still read.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from .beats import BeatParams
from .errors import InputError
from .flow import FlowParams
from .params import Params
from .particles import GridParams, ParticleGrid
from .pillars import PillarParams
from .atomic import atomic_write_text
from .model.params import ModelParams
from .fit.options import DiagnoseOptions, FitOptions

__all__ = ["Session", "SESSION_VERSION", "SESSION_FORMAT"]

SESSION_VERSION = 2
SESSION_FORMAT = "napari-eht-vp session"


@dataclasses.dataclass
class Session(Params):
    """All inputs of a tracking run (see the module docstring for the JSON layout)."""

    video: str | None = None
    channel: int | None = None
    z: int | None = None
    time_axis: str | None = None
    position: int | None = None
    fps: float | None = None
    pixel_size_um: float | None = None
    roi: list | None = None
    grid: GridParams = dataclasses.field(default_factory=GridParams)
    particles: ParticleGrid | None = None
    pillars: PillarParams = dataclasses.field(default_factory=PillarParams)
    flow: FlowParams = dataclasses.field(default_factory=FlowParams)
    beats: BeatParams = dataclasses.field(default_factory=BeatParams)
    model: ModelParams | None = None
    fit: FitOptions | None = None
    diagnose: DiagnoseOptions | None = None
    version: int = SESSION_VERSION
    format: str = SESSION_FORMAT

    def __post_init__(self):
        for name, cls in (("grid", GridParams), ("pillars", PillarParams), ("flow", FlowParams), ("beats", BeatParams)):
            v = getattr(self, name)
            if v is None:
                setattr(self, name, cls())
            elif isinstance(v, dict):
                setattr(self, name, cls.from_dict(v))
            elif not isinstance(v, cls):
                raise InputError(f"Session.{name} must be a {cls.__name__} or a dict, got {type(v).__name__}.",
                                 param=name)
        if self.roi is not None:
            self.roi = np.asarray(self.roi, float).tolist()
        if self.particles is not None:
            self.particles = ParticleGrid.from_dict(self.particles)
        for name in ("fps", "pixel_size_um"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and v > 0):
                raise InputError(f"Session.{name} must be a positive number or null, got {v!r}.", param=name)
        for name, cls in (("model", ModelParams), ("fit", FitOptions), ("diagnose", DiagnoseOptions)):
            if getattr(self, name) is not None:
                setattr(self, name, _section_from(name, cls, getattr(self, name)))

    def model_params(self) -> ModelParams:
        """The model of this session (:class:`ModelParams`; the defaults when ``model`` is None)
        with the pillar stiffness of ``pillars`` (µN/µm; given, or from the pillar geometry)
        where it is known."""
        mp = self.model if self.model is not None else ModelParams()
        k = self.pillars.stiffness()  # the given stiffness, else from the geometry; None if unknown
        if k is None:
            return mp
        return mp.replace(pillar_k_uN_per_um=k[0], pillar_k_right_uN_per_um=None if k[1] == k[0] else k[1])

    def fit_options(self) -> FitOptions:
        """The base fit's options of this session (``fit``; the defaults when it is None)."""
        return self.fit if self.fit is not None else FitOptions()

    def diagnose_options(self) -> DiagnoseOptions:
        """The closed loop's options of this session (``diagnose``; the defaults when it is None)."""
        return self.diagnose if self.diagnose is not None else DiagnoseOptions()

    def set_particles(self, positions_px, track_id=None, row=None, col=None) -> "Session":
        """Store VP rest positions (N, 2) px with their ids and grid indices (−1: off-grid), or
        a :class:`~.particles.ParticleGrid` as the first argument."""
        if isinstance(positions_px, ParticleGrid):
            self.particles = positions_px
        else:
            self.particles = ParticleGrid.from_points(positions_px, track_id, row, col)
        return self

    # -- I/O -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = super().to_dict()
        d["flow"] = self.flow.to_dict()
        d = {"format": SESSION_FORMAT, "version": SESSION_VERSION, **{k: v for k, v in d.items() if k not in ("format", "version")}}
        return d

    def save(self, path, *, folder=None) -> Path:
        """Write the session atomically as JSON (see the module docstring for the paths).

        ``folder``: the folder the file will finally live in when it is written elsewhere
        first (run folders are staged); default: ``path``'s folder."""
        path = Path(path)
        d = self.to_dict()
        if d.get("video"):
            v = Path(d["video"]).expanduser().resolve()
            d["video"] = str(v)
            base = Path(folder) if folder is not None else path.parent
            try:
                d["video_relative"] = os.path.relpath(v, base.resolve())
            except ValueError:  # another drive (Windows)
                pass
        return atomic_write_text(path, json.dumps(d, indent=2) + "\n")

    @classmethod
    def load(cls, path) -> "Session":
        """Read a session file; relative video paths are resolved against the file's folder."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise InputError(f"{path}: cannot read the session file ({exc}).") from exc
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: not a valid JSON session file ({exc.msg} at line {exc.lineno}).") from exc
        if not isinstance(d, dict):
            raise InputError(f"{path}: a session file must contain a JSON object.")
        fmt = d.get("format", SESSION_FORMAT)
        if fmt != SESSION_FORMAT:
            raise InputError(f"{path}: not a napari-eht-vp session (format {fmt!r}).")
        version = d.get("version", SESSION_VERSION)
        if not isinstance(version, int) or version > SESSION_VERSION or version < 1:
            raise InputError(f"{path}: session version {version!r} is not supported by this napari-eht-vp "
                             f"(supports 1..{SESSION_VERSION}); update the software.")
        rel = d.pop("video_relative", None)
        try:
            s = cls.from_dict(d)
        except InputError as exc:
            raise InputError(f"{path}: {exc}", param=exc.param) from exc
        except (TypeError, ValueError) as exc:
            raise InputError(f"{path}: malformed session ({exc}).") from exc
        s.video = _resolve_video(path, s.video, rel)
        return s


def _section_from(name: str, cls: type[Params], value) -> Params:
    """``Session.<name>`` as a ``cls`` (:class:`ModelParams`, :class:`FitOptions`,
    :class:`DiagnoseOptions`): one as is, or a JSON object of its fields (older files may give
    only some; the others take their defaults). A refusal names the entry (``"model.E_kPa"``,
    ``"fit.E_kPa"``)."""
    if isinstance(value, cls):
        return value
    if not isinstance(value, dict):
        raise InputError(f"Session.{name} must be {cls.__name__}, a JSON object of its fields or null, "
                         f"got {type(value).__name__}.", param=name)
    try:
        return cls.from_dict(value)
    except InputError as exc:
        raise InputError(f"Session.{name}: {exc}", param=_under(name, exc.param)) from exc


def _under(name: str, param):
    """``param`` (a str, a tuple of them, or None) as the param of session entry ``name``."""
    if param is None:
        return name
    if not isinstance(param, str):
        return tuple(_under(name, p) for p in param)
    return param if param == name or param.startswith(name + ".") else f"{name}.{param}"


def _resolve_video(session_path: Path, video: str | None, relative: str | None) -> str | None:
    """The recording a session file means (see the module docstring)."""
    if not video and not relative:
        return video
    here = session_path.resolve().parent
    candidates = []
    if relative:
        candidates.append(here / relative)
    if video:
        v = Path(video).expanduser()
        candidates.append(v if v.is_absolute() else here / v)  # version 1: relative to the session file
    for c in candidates:
        if c.exists():
            return str(c.resolve())
    return str(candidates[-1] if video else candidates[0])
