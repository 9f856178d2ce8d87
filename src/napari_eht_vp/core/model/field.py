"""Spatial fields over the tissue: values on a coarse grid of control points, bilinear in between.

A field of layout ``R × C`` has control points at ``η_i`` (i < R) across the tissue and
``ξ_j`` (j < C) along it, evenly spaced over the normalised element coordinates of
:mod:`.effects` (``η = −1`` top row … ``+1`` bottom row, ``ξ = −1`` left end … ``+1`` right end;
a layout with one row or one column is constant in that direction). Between control points the
field is bilinear; beyond the outermost ones (the connectors to the pillars) it is the value at
the edge. A field's parameters are named ``{prefix}{R}x{C}_{i}_{j}`` (e.g. ``m3x5_0_4``: the
multiplier of the top-right control point of a 3 × 5 layout), so a parameter name carries its
own layout and several layouts can act together.

Layouts nest: the control points of ``R × C`` are a subset of those of ``R' × C'`` when
``R' − 1`` is a multiple of ``R − 1`` (and the same for columns), and then the bilinear
``R × C`` field *is* the bilinear ``R' × C'`` field of its values at the finer points
(:func:`nesting_matrix`). The fitting side uses this to score many layouts from one set of
derivatives.
"""

from __future__ import annotations

import functools
import re

import numpy as np

#: largest layout a field parameter may name (rows, columns)
MAX_ROWS, MAX_COLS = 9, 33

_KEY = re.compile(r"^([a-z]+)(\d+)x(\d+)_(\d+)_(\d+)$")


def field_key(prefix: str, rows: int, cols: int, i: int, j: int) -> str:
    """Parameter name of control point (i, j) of an ``rows × cols`` layout."""
    return f"{prefix}{int(rows)}x{int(cols)}_{int(i)}_{int(j)}"


def parse_field_key(name: str, prefix: str) -> tuple[int, int, int, int] | None:
    """(rows, cols, i, j) of a field parameter name with this prefix, or None if it is not one."""
    return _parse_field_key(str(name), prefix)


@functools.lru_cache(maxsize=8192)
def _parse_field_key(name: str, prefix: str) -> tuple[int, int, int, int] | None:
    """parse_field_key of a str name (memoised: a pure function of the two strings)."""
    m = _KEY.match(name)
    if m is None or m.group(1) != prefix:
        return None
    _, R, C, i, j = m.groups()
    R, C, i, j = int(R), int(C), int(i), int(j)
    if not (1 <= R <= MAX_ROWS and 1 <= C <= MAX_COLS and i < R and j < C):
        return None
    return R, C, i, j


def layout_keys(prefix: str, rows: int, cols: int) -> list[str]:
    """All parameter names of a layout, row by row (top row first, left to right)."""
    return list(_layout_keys(prefix, int(rows), int(cols)))


@functools.lru_cache(maxsize=256)
def _layout_keys(prefix: str, rows: int, cols: int) -> tuple[str, ...]:
    """layout_keys as a tuple (memoised: a pure function of prefix and layout)."""
    return tuple(field_key(prefix, rows, cols, i, j) for i in range(rows) for j in range(cols))


def control_coords(n: int) -> np.ndarray:
    """Normalised coordinates of ``n`` control points: evenly over [−1, 1] (one point: 0)."""
    return np.zeros(1) if n == 1 else np.linspace(-1.0, 1.0, int(n))


def _hat_weights(x: np.ndarray, n: int) -> np.ndarray:
    """(len(x), n) piecewise-linear interpolation weights at coordinates x (clamped to [−1, 1])."""
    x = np.asarray(x, float)
    if n == 1:
        return np.ones((x.size, 1))
    pos = (np.clip(x, -1.0, 1.0) + 1.0) * 0.5 * (n - 1)
    k = np.clip(np.floor(pos).astype(int), 0, n - 2)
    w = pos - k
    W = np.zeros((x.size, n))
    W[np.arange(x.size), k] = 1.0 - w
    W[np.arange(x.size), k + 1] = w
    return W


def interpolation_matrix(xi: np.ndarray, eta: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """(len(xi), rows·cols) bilinear weights: field values at (ξ, η) = matrix @ control values
    (control values row by row, as :func:`layout_keys`)."""
    Wr = _hat_weights(eta, rows)
    Wc = _hat_weights(xi, cols)
    return (Wr[:, :, None] * Wc[:, None, :]).reshape(len(Wr), rows * cols)


def layout_values(values: dict, prefix: str, null: float) -> dict:
    """{(rows, cols): (rows, cols) array} of every layout that ``values`` names (missing control
    points of a named layout take the null value)."""
    out: dict = {}
    for name, v in values.items():
        parsed = parse_field_key(name, prefix)
        if parsed is None:
            continue
        R, C, i, j = parsed
        table = out.get((R, C))
        if table is None:
            table = out[(R, C)] = np.full((R, C), float(null))
        table[i, j] = float(v)
    return out


def nesting_matrix(fine: tuple[int, int], coarse: tuple[int, int]) -> np.ndarray:
    """(Rf·Cf, Rc·Cc) matrix P with fine control values = P @ coarse control values, for a coarse
    layout that nests in the fine one (raises ValueError otherwise)."""
    (Rf, Cf), (Rc, Cc) = fine, coarse
    if not nests(coarse, fine):
        raise ValueError(f"layout {Rc}x{Cc} does not nest in {Rf}x{Cf}")
    eta = np.repeat(control_coords(Rf), Cf)
    xi = np.tile(control_coords(Cf), Rf)
    return interpolation_matrix(xi, eta, Rc, Cc)


def nests(coarse: tuple[int, int], fine: tuple[int, int]) -> bool:
    """True when every control point of ``coarse`` is one of ``fine`` (so its bilinear field is a
    bilinear field of ``fine``)."""
    def ok(c, f):
        return c == 1 or (f >= c and (f - 1) % (c - 1) == 0)

    return ok(coarse[0], fine[0]) and ok(coarse[1], fine[1])


def _tributary(n: int) -> np.ndarray:
    """Widths (normalised units, sum 2) of the strips of [−1, 1] that n control points stand for."""
    if n == 1:
        return np.full(1, 2.0)
    w = np.full(n, 2.0 / (n - 1))
    w[0] = w[-1] = 1.0 / (n - 1)
    return w


def difference_matrix(rows: int, cols: int) -> np.ndarray:
    """(n_edges, rows·cols) scaled first differences between neighbouring control points
    (read-only: one shared array per layout).

    Edge (p, q) along a direction with spacing h (normalised units), in a row/column that stands
    for a strip of width t across it (trapezoid rule), gets the row ``(f_q − f_p)/h · √(h·t/4)``,
    so the sum of squares is the mean of |∇f|² over the tissue's normalised square [−1, 1]² for a
    bilinear field (a smooth field costs the same at every resolution).
    """
    return _difference_matrix(int(rows), int(cols))


@functools.lru_cache(maxsize=256)
def _difference_matrix(rows: int, cols: int) -> np.ndarray:
    """difference_matrix (memoised: a pure function of the layout; the array is read-only)."""
    n = rows * cols
    idx = np.arange(n).reshape(rows, cols)
    out = []
    if cols > 1:
        h = 2.0 / (cols - 1)
        for i, t in enumerate(_tributary(rows)):
            for j in range(cols - 1):
                row = np.zeros(n)
                row[idx[i, j]], row[idx[i, j + 1]] = -1.0, 1.0
                out.append(row * np.sqrt(h * t / 4.0) / h)
    if rows > 1:
        h = 2.0 / (rows - 1)
        for j, t in enumerate(_tributary(cols)):
            for i in range(rows - 1):
                row = np.zeros(n)
                row[idx[i, j]], row[idx[i + 1, j]] = -1.0, 1.0
                out.append(row * np.sqrt(h * t / 4.0) / h)
    D = np.array(out) if out else np.zeros((0, n))
    D.setflags(write=False)
    return D


def mean_weights(rows: int, cols: int) -> np.ndarray:
    """(rows·cols,) weights (sum 1) of the control values in the field's mean over the tissue
    (trapezoid rule: the integral of the bilinear field over [−1, 1]², / 4; read-only: one shared
    array per layout)."""
    return _mean_weights(int(rows), int(cols))


@functools.lru_cache(maxsize=256)
def _mean_weights(rows: int, cols: int) -> np.ndarray:
    """mean_weights (memoised: a pure function of the layout; the array is read-only)."""
    w = np.outer(_tributary(rows), _tributary(cols)).ravel() / 4.0
    w.setflags(write=False)
    return w
__all__ = [
    "MAX_ROWS", "MAX_COLS", "field_key", "parse_field_key", "layout_keys", "control_coords",
    "interpolation_matrix", "layout_values", "nesting_matrix", "nests", "difference_matrix", "mean_weights",
]
