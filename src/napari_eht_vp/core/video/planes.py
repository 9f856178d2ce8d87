"""What the microscope-format backends (:mod:`.nikon`, :mod:`.zeiss`) share: importing their
optional reader library with an error that names the extra, choosing one channel / z-plane /
position of a multi-dimensional recording, and the frame rate from time stamps."""

from __future__ import annotations

import importlib
import warnings

import numpy as np

from ..errors import DataWarning, MissingExtraError, VideoReadError

#: selection argument of each axis letter (as the CLI names them: --channel, --z, --position)
_SELECTORS = {"C": "channel", "Z": "z", "P": "position"}
_WORDS = {"C": "channel", "Z": "z-plane"}


def import_extra(module: str, extra: str, path, what: str):
    """Import ``module`` (the reader library of an optional extra) or raise
    :class:`~napari_eht_vp.core.errors.MissingExtraError` naming ``pip install "napari-eht-vp[extra]"``."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(path, what, module, extra) from exc


def read_opened(path, handle, read, what: str, fix: str):
    """``read()`` (interpreting the opened file ``handle``); on any failure the handle is closed
    and the error is a :class:`VideoReadError` ("not a readable {what} file ...", ``fix``)."""
    try:
        return read()
    except VideoReadError:
        handle.close()
        raise
    except Exception as exc:
        handle.close()
        raise VideoReadError(path, f"not a readable {what} file: corrupt, truncated or of an unknown layout "
                             f"({type(exc).__name__}: {exc}).", fix) from exc


def select_planes(path, sizes: dict[str, int], *, channel: int | None, z: int | None, position: int | None,
                  position_word: str = "position") -> dict[str, int]:
    """The index on every non-time axis of a (T, [P], [Z], [C]) recording.

    ``sizes``: axis letter → length for every axis except Y and X (``T`` time, ``P``
    positions / scenes, ``Z`` planes, ``C`` channels; other letters are axes this package
    cannot interpret). An axis of length > 1 must be chosen (``channel=`` / ``z=`` /
    ``position=``); a choice for an axis the file lacks or out of its range is an error.
    Returns ``{letter: index}`` for P, Z and C (0 where the axis has length 1 or is absent).
    """
    chosen = {"C": channel, "Z": z, "P": position}
    sel: dict[str, int] = {}
    unknown = {a: n for a, n in sizes.items() if a not in ("T", *_SELECTORS) and n > 1}
    if unknown:
        desc = ", ".join(f"{a} ({n})" for a, n in unknown.items())
        raise VideoReadError(path, f"the recording has axes this package cannot interpret: {desc} "
                             f"(all axes: {dict(sizes)}).", "Export a single time series (T, Y, X).")
    for letter, name in _SELECTORS.items():
        value, n = chosen[letter], int(sizes.get(letter, 1))
        word = position_word if letter == "P" else _WORDS[letter]
        if value is None:
            if n > 1:
                raise VideoReadError(path, f"the recording has {n} {word}s ({letter} axis; all axes: {dict(sizes)}); "
                                     "a recording to analyse must be a single time series.",
                                     f"Pick one with {name}= (0…{n - 1}).", param=name)
            sel[letter] = 0
            continue
        if letter not in sizes:
            raise VideoReadError(path, f"{name}={value} was given but the recording has no {word} axis "
                                 f"(axes {dict(sizes)}).", f"Leave {name} unset.", param=name)
        if not -n <= int(value) < n:
            raise VideoReadError(path, f"{name}={value} is out of range: the recording has {n} {word}(s) "
                                 f"(0…{n - 1}).", f"Pass {name}= between 0 and {n - 1}.", param=name)
        sel[letter] = int(value) % n
    return sel


def fps_from_times(path, times_s, what: str, md: dict) -> float | None:
    """Frame rate (frames/s) from the acquisition times (s) of consecutive frames: 1 / the
    median interval. Records the interval statistics in ``md`` and warns
    (:class:`~napari_eht_vp.core.errors.DataWarning`) when intervals vary by more than 10 %
    (dropped frames, a paused acquisition): the analysis assumes evenly spaced frames."""
    t = np.asarray(times_s, float)
    t = t[np.isfinite(t)]
    if t.size < 2:
        return None
    dt = np.diff(t)
    if not np.all(dt > 0):
        md["frame_times_problem"] = f"{what} are not increasing"
        return None
    med = float(np.median(dt))
    md["frame_interval_s"] = {"median": med, "min": float(dt.min()), "max": float(dt.max()),
                              "source": what}
    spread = float(np.max(np.abs(dt - med)) / med)
    if spread > 0.10:
        worst = int(np.argmax(np.abs(dt - med)))
        warnings.warn(f"{path}: the frame intervals are uneven ({what}: median {med * 1e3:.3g} ms, frames "
                      f"{worst}→{worst + 1} {dt[worst] * 1e3:.3g} ms); the analysis assumes evenly spaced frames "
                      f"at {1 / med:.4g} frames/s (dropped frames or a paused acquisition?).",
                      DataWarning, stacklevel=4)
    return 1.0 / med


def planes_to_choose(sizes: dict[str, int]) -> dict[str, int]:
    """``{"channel": n_C, "z": n_Z, "position": n_P}`` for the axes of ``sizes`` (letter → length,
    as :func:`select_planes` takes them) with more than one entry, when the recording has a time
    axis (T) beside them: the choices ``read_video`` needs (empty without a T axis)."""
    if int(sizes.get("T", 1)) < 2:
        return {}
    return {name: int(sizes[a]) for a, name in _SELECTORS.items() if int(sizes.get(a, 1)) > 1}
