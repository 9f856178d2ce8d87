"""Small JSON input files of a tracking run: ``ROI.json`` and ``P.json`` (pillar points).

* ``ROI.json``: a JSON list of ``[y, x]`` vertices in px (or ``{"roi": [...]}``).
* ``P.json``: ``{"left": [[y, x], ...], "right": [[y, x], ...]}`` px (pillar-top points at rest;
  a single ``[y, x]`` per side is accepted).

Used by ``eht-vp track`` and ``eht-vp batch``; errors name the file and the first bad entry.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .errors import InputError

__all__ = ["read_json", "read_roi_json", "read_pillars_json"]


def read_json(path, what: str, *, param: str | None = None):
    """Parsed JSON of ``path``; :class:`InputError` naming ``what`` (``param``: the input the file
    gives) when unreadable or invalid."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} file ({exc}).", param=param) from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: the {what} file is not valid JSON ({exc.msg}, line {exc.lineno}).",
                         param=param) from exc


def read_roi_json(path):
    """ROI polygon from ``ROI.json`` (a list of [y, x], or {"roi": [...]})."""
    d = read_json(path, "ROI", param="roi")
    if isinstance(d, dict):
        d = d.get("roi", d.get("polygon"))
    if not isinstance(d, list) or not d:
        raise InputError(f"{path}: an ROI file must hold a list of [y, x] vertices (px).", param="roi")
    _check_points(path, d, "ROI", param="roi")
    return d


def _check_points(path, pts, what, *, param: str) -> None:
    """A list of [y, x] pairs of finite numbers, or an InputError naming the first bad entry."""
    if not isinstance(pts, list) or not pts:
        raise InputError(f"{path}: {what} must be a non-empty list of [y, x] points (px).", param=param)
    for i, v in enumerate(pts):
        ok = (isinstance(v, (list, tuple)) and len(v) == 2
              and all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v))
        if not ok:
            raise InputError(f"{path}: {what}: entry {i} is {json.dumps(v)}; each entry must be [y, x] with two "
                             "finite numbers (px).", param=param)


def read_pillars_json(path):
    """``{"left": [[y, x], ...], "right": [...]}`` from ``P.json``."""
    d = read_json(path, "pillars", param="pillars")
    if not isinstance(d, dict) or "left" not in d or "right" not in d:
        raise InputError(f'{path}: a pillars file must be {{"left": [[y, x], ...], "right": [[y, x], ...]}} (px).',
                         param="pillars")
    out = {}
    for side in ("left", "right"):
        v = d[side]
        if isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(c, (int, float)) for c in v):
            v = [v]  # a single point
        _check_points(path, v, f"the {side} pillar", param="pillars")
        out[side] = v
    return out
