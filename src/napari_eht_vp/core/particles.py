"""Virtual particles (VPs): a grid of material points on the tissue, aligned with its axis.

Two layouts (:class:`GridParams`):

* ``rows × cols`` (default 5 × 20): a *conforming* grid. Columns are lines perpendicular to
  the tissue axis, evenly spaced along the axis over the inset ROI; on each column the
  ``rows`` points are evenly spaced across the ROI's width *at that column*. On a tissue that
  narrows in its middle the rows follow the edges, so every column has all rows and the grid
  is a proper (rows × cols) network for the mechanical model. Along the axis the grid covers
  the part of the inset ROI whose width is at least ``min_width_fraction`` (30 %) of its
  widest column, so rounded ROI ends do not produce collapsed columns.
* ``spacing_um``: a regular square lattice with the given spacing (µm, needs the pixel size),
  rotated with the axis and centred on the inset ROI, keeping only points inside it; ``row``
  and ``col`` are the lattice indices.

The inset is measured from the ROI outline *and* the image border (px). Each VP keeps an id,
its row (across the axis, 0 = the side of −perp) and its column (along the axis, 0 = nearest
the left pillar).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage as ndi

from .errors import InputError, MetadataError, require_positive
from .params import Params, ui
from .roi import as_polygon, check_roi, roi_mask, signed_distance_to_polygon
from .geometry import perpendicular, resolve_axis

__all__ = ["GridParams", "ParticleGrid", "GridGeometry", "make_grid", "resolve_axis", "grid_geometry", "check_grid"]


@dataclasses.dataclass
class GridParams(Params):
    """Layout of the virtual-particle grid.

    rows, cols : number of rows (across the axis) and columns (along the axis); used when
        ``spacing_um`` is None.
    spacing_um : lattice spacing (µm) instead of rows × cols (needs the pixel size).
    inset_px : minimum distance (px) of every VP from the ROI outline and the image border.
    min_width_fraction : rows × cols layout only: columns are placed where the inset ROI is at
        least this fraction of its maximum width.
    """

    rows: int | None = ui(5, label="rows", min=1, max=500,
                          help="Particles across the tissue (top to bottom). More rows map the width finer.")
    cols: int | None = ui(20, label="columns", min=1, max=2000,
                          help="Particles along the tissue (pillar to pillar). More columns map the length finer.")
    spacing_um: float | None = ui(None, label="spacing", unit="µm", min=0.1, max=10000, step=5.0,
                                  none="rows × columns",
                                  help="Distance between neighbouring particles instead of rows × columns "
                                       "(untick to use it; needs the pixel size).")
    inset_px: float = ui(5.0, label="distance from the edge", unit="px", min=0, max=1000, advanced=True,
                         help="No particle closer than this to the ROI outline or the image border. Increase it "
                              "when edge particles sit on the background.")
    min_width_fraction: float = ui(0.3, label="narrowest column", min=0, max=1, step=0.05, advanced=True,
                                   help="Rows × columns only: columns are placed where the tissue is at least this "
                                        "fraction of its widest part wide.")

    param_prefix = "grid"

    def validate(self) -> "GridParams":
        if self.spacing_um is not None:
            if not (np.isfinite(self.spacing_um) and self.spacing_um > 0):
                raise InputError(f"Grid spacing must be > 0 µm (got {self.spacing_um}); give a positive spacing_um.",
                                 param="grid.spacing_um")
        else:
            for name in ("rows", "cols"):
                v = getattr(self, name)
                if v is None or not (np.isfinite(float(v)) and int(v) == v and int(v) >= 1):
                    raise InputError(f"Grid {name} must be a positive integer (got {v}); give e.g. rows=5, cols=20, "
                                     "or a spacing_um.", param=f"grid.{name}")
        if self.inset_px < 0:
            raise InputError(f"Grid inset must be >= 0 px (got {self.inset_px}).", param="grid.inset_px")
        if not 0 <= self.min_width_fraction <= 1:
            raise InputError("Grid min_width_fraction must lie in [0, 1].", param=self.param_of("min_width_fraction"))
        return self


@dataclasses.dataclass(eq=False)
class ParticleGrid:
    """Virtual particles at rest (reference frame): the one representation of a particle set
    (made by :func:`make_grid`, edited in the GUI, stored in the session, tracked).

    positions_px : (N, 2) [y, x] px.
    track_id, row, col : (N,) int; ids are unique; row/col −1 = not on the grid (added by hand).
    n_rows, n_cols : grid size (for the spacing layout: lattice extent).
    axis_yx : (2,) unit vector of the tissue axis (left → right pillar).
    params : the :class:`GridParams` the grid was made with (None for edited/loaded sets).

    Two grids are equal when their :meth:`to_dict` are.
    """

    positions_px: np.ndarray
    track_id: np.ndarray
    row: np.ndarray
    col: np.ndarray
    n_rows: int
    n_cols: int
    axis_yx: np.ndarray
    params: GridParams | None = None

    def __post_init__(self):
        self.positions_px = np.asarray(self.positions_px, float).reshape(-1, 2)
        n = self.positions_px.shape[0]
        try:
            self.track_id = np.asarray(self.track_id, int).reshape(n)
            self.row = np.asarray(self.row, int).reshape(n)
            self.col = np.asarray(self.col, int).reshape(n)
        except ValueError as exc:
            raise InputError(f"Particle grid: {n} positions but track_id/row/col of another length ({exc}).") from exc
        if len(np.unique(self.track_id)) != n:
            raise InputError("Particle grid: track ids must be unique.")
        self.n_rows, self.n_cols = int(self.n_rows), int(self.n_cols)
        self.axis_yx = np.asarray(self.axis_yx, float)
        if isinstance(self.params, dict):
            self.params = GridParams.from_dict(self.params)

    @classmethod
    def from_points(cls, positions_px, track_id=None, row=None, col=None, axis_yx=(0.0, 1.0),
                    params: GridParams | None = None) -> "ParticleGrid":
        """Particles from positions (N, 2) px and optional ids (default 0…N−1) and grid indices
        (default −1); the grid size is the largest row/column index + 1."""
        p = np.asarray(positions_px, float).reshape(-1, 2)
        n = p.shape[0]
        row = np.full(n, -1) if row is None else np.asarray(row, int).reshape(-1)
        col = np.full(n, -1) if col is None else np.asarray(col, int).reshape(-1)
        return cls(positions_px=p, track_id=np.arange(n) if track_id is None else track_id, row=row, col=col,
                   n_rows=int(max(row.max(initial=-1), -1)) + 1, n_cols=int(max(col.max(initial=-1), -1)) + 1,
                   axis_yx=axis_yx, params=params)

    def __len__(self) -> int:
        return self.positions_px.shape[0]

    def __eq__(self, other) -> bool:
        return isinstance(other, ParticleGrid) and self.to_dict() == other.to_dict()

    @property
    def perp_yx(self) -> np.ndarray:
        return perpendicular(self.axis_yx)

    def to_dict(self) -> dict:
        return {
            "positions_px": self.positions_px.tolist(), "track_id": self.track_id.tolist(),
            "row": self.row.tolist(), "col": self.col.tolist(), "n_rows": int(self.n_rows),
            "n_cols": int(self.n_cols), "axis_yx": self.axis_yx.tolist(),
            "params": self.params.to_dict() if self.params is not None else None,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ParticleGrid":
        """From :meth:`to_dict` output; ``n_rows``/``n_cols``/``axis_yx``/``params`` may be
        missing (older session files store positions, ids, rows and columns only)."""
        if isinstance(d, ParticleGrid):
            return d
        try:
            extra = sorted(set(d) - {"positions_px", "track_id", "row", "col", "n_rows", "n_cols", "axis_yx",
                                     "params"})
            if extra:
                raise InputError(f"Particle grid: unknown key(s) {extra}.")
            g = cls.from_points(d["positions_px"], d.get("track_id"), d.get("row"), d.get("col"),
                                axis_yx=d.get("axis_yx") or (0.0, 1.0),
                                params=GridParams.from_dict(d["params"]) if d.get("params") else None)
            if d.get("n_rows") is not None:
                g.n_rows = int(d["n_rows"])
            if d.get("n_cols") is not None:
                g.n_cols = int(d["n_cols"])
            return g
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise InputError(f"Particle grid: malformed description ({exc}).") from exc


def _inset_distance(poly, shape_yx):
    """Distance (px) to the nearest pixel outside the ROI ∩ image, for each pixel."""
    mask = roi_mask(poly, shape_yx)
    padded = np.pad(mask, 1)
    return ndi.distance_transform_edt(padded)[1:-1, 1:-1]


def _sample(dist, pts_yx):
    return ndi.map_coordinates(dist, [pts_yx[..., 0], pts_yx[..., 1]], order=1, mode="constant", cval=0.0)


def _exact_inset(pts_yx, poly, shape_yx):
    """Exact distance (px) of points to the ROI outline (negative outside) and the image border
    (pixel centres 0 … Y−1, X−1), whichever is smaller."""
    p = np.asarray(pts_yx, float)
    flat = p.reshape(-1, 2)
    d = signed_distance_to_polygon(flat, poly)
    Y, X = shape_yx
    border = np.minimum.reduce([flat[:, 0], Y - 1 - flat[:, 0], flat[:, 1], X - 1 - flat[:, 1]])
    return np.minimum(d, border).reshape(p.shape[:-1])


#: an auto-generated end column is moved inwards until it spans at least this fraction of its
#: neighbour's width (a column cut short by a slanted or rounded ROI end is not placed)
END_WIDTH_RATIO = 0.85
#: a column narrower than this fraction of a neighbouring column is degenerate
DEGENERATE_WIDTH_RATIO = 0.5
#: an element (neighbouring VPs of one row, or of one column) tilting more than this (degrees)
#: off the tissue axis (or off its perpendicular) is degenerate
MAX_ELEMENT_TILT_DEG = 45.0


def _width(e) -> float:
    return (e[1] - e[0]) if e is not None else -1.0


def _full_width_ends(s_lo, s_hi, cols, extent, step=0.25, probe_px=2.0):
    """Move the end columns (axial positions ``s_lo``, ``s_hi`` px) inwards until each spans the
    tissue's full width: ``extent(s)`` is the column's (q0, q1) extent across the axis (px) at ``s``
    (None where there is none). An end column is placed where

    * both edges of its extent run at most :data:`MAX_ELEMENT_TILT_DEG` off the axis over the next
      ``probe_px`` inwards (a column cut by a slanted or rounded ROI end meets the end, which runs
      across the axis, instead of the tissue's sides), and
    * it spans at least :data:`END_WIDTH_RATIO` of its neighbour's width.

    Coarse 1 px steps, then one back and ``step`` steps."""
    max_slope = float(np.tan(np.deg2rad(MAX_ELEMENT_TILT_DEG)))

    def advance(s, toward, other):
        def ok(s):
            lo, hi = (s, other) if toward > 0 else (other, s)
            if hi - lo < cols - 1:  # too short: make_grid's spacing check reports it
                return True
            e, e_in = extent(s), extent(s + toward * probe_px)
            if e is None:
                return False
            if e_in is not None and max(abs(e_in[0] - e[0]), abs(e_in[1] - e[1])) > max_slope * probe_px:
                return False
            nb = extent(s + toward * (hi - lo) / (cols - 1))
            return _width(e) >= END_WIDTH_RATIO * _width(nb)

        start = s
        while not ok(s):
            s += toward * 1.0
        if s != start:
            s -= toward * 1.0
            while not ok(s):
                s += toward * step
        return s

    for _ in range(2):  # the ends interact only through the column spacing
        s_lo = advance(s_lo, +1, s_hi)
        s_hi = advance(s_hi, -1, s_lo)
    return s_lo, s_hi


@dataclasses.dataclass
class GridGeometry:
    """Shape of a VP grid relative to the tissue axis (all px / degrees).

    col : (C,) column indices present; s_px : (C,) mean axial position of each column;
    width_px : (C,) extent across the axis (last row − first row, along ``perp``; NaN with < 2
    points); rows_per_col : (C,) number of VPs; axial_tilt_deg : (C−1,) largest angle between the
    axis and an element joining neighbouring columns in one row (90 when the columns are out of
    order); transverse_tilt_deg : (C,) largest angle between ``perp`` and an element joining
    neighbouring rows of one column.
    """

    col: np.ndarray
    s_px: np.ndarray
    width_px: np.ndarray
    rows_per_col: np.ndarray
    axial_tilt_deg: np.ndarray
    transverse_tilt_deg: np.ndarray

    def problems(self) -> list[str]:
        """Degenerate columns, each as a sentence naming the column and what is wrong."""
        out = []
        w = self.width_px
        C = len(self.col)
        for k in range(C):
            for nb in (k - 1, k + 1):
                if 0 <= nb < C and self.rows_per_col[k] == self.rows_per_col[nb] and np.isfinite(w[k]) \
                        and np.isfinite(w[nb]) and w[nb] > 0 and w[k] < DEGENERATE_WIDTH_RATIO * w[nb]:
                    out.append(f"column {self.col[k]} spans {max(w[k], 0):.0f} px across the axis, "
                               f"{max(w[k], 0) / w[nb]:.0%} of column {self.col[nb]}'s {w[nb]:.0f} px")
                    break
            if self.transverse_tilt_deg[k] > MAX_ELEMENT_TILT_DEG:
                out.append(f"column {self.col[k]} tilts {self.transverse_tilt_deg[k]:.0f}° off the "
                           "perpendicular to the axis")
        for k, t in enumerate(self.axial_tilt_deg):
            if t > MAX_ELEMENT_TILT_DEG:
                out.append(f"the elements between columns {self.col[k]} and {self.col[k + 1]} tilt up to "
                           f"{t:.0f}° off the axis")
        return out


def grid_geometry(positions_px, row, col, axis_yx) -> GridGeometry:
    """:class:`GridGeometry` of VPs at rest (``positions_px`` (N, 2) [y, x] px, ``row``/``col`` (N,)
    indices, ``axis_yx`` the unit tissue axis). Points off the grid (row or col < 0) are ignored."""
    p = np.asarray(positions_px, float).reshape(-1, 2)
    row = np.asarray(row, int)
    col = np.asarray(col, int)
    on = (row >= 0) & (col >= 0)  # points added by hand off the grid have row = col = -1
    p, row, col = p[on], row[on], col[on]
    axis = resolve_axis(axis_yx)
    s = p @ axis
    q = p @ perpendicular(axis)
    cols = np.unique(col)
    s_c = np.array([s[col == j].mean() for j in cols])
    width = np.full(len(cols), np.nan)
    n_in = np.zeros(len(cols), int)
    ttilt = np.zeros(len(cols))
    for k, j in enumerate(cols):
        m = col == j
        n_in[k] = int(m.sum())
        if n_in[k] < 2:
            continue
        o = np.argsort(row[m])
        qs, ss = q[m][o], s[m][o]
        width[k] = qs[-1] - qs[0]
        ttilt[k] = float(np.degrees(np.arctan2(np.abs(np.diff(ss)), np.diff(qs))).max())
    atilt = np.zeros(max(len(cols) - 1, 0))
    for k in range(len(cols) - 1):
        a, b = col == cols[k], col == cols[k + 1]
        common = np.intersect1d(row[a], row[b])
        if common.size == 0:
            continue
        ia = {r: i for r, i in zip(row[a], np.flatnonzero(a))}
        ib = {r: i for r, i in zip(row[b], np.flatnonzero(b))}
        ang = [np.degrees(np.arctan2(abs(q[ib[r]] - q[ia[r]]), s[ib[r]] - s[ia[r]])) for r in common]
        atilt[k] = float(max(ang))
    return GridGeometry(col=cols, s_px=s_c, width_px=width, rows_per_col=n_in, axial_tilt_deg=atilt,
                        transverse_tilt_deg=ttilt)


GRID_FIX = ("Move the column's points across the tissue's full width, on a line perpendicular to the "
            "pillar axis (or delete the column), or regenerate the grid from an ROI whose ends are "
            "perpendicular to the axis (the automatic ROI, suggest_roi, cuts them so).")


def check_grid(grid: "ParticleGrid", what: str = "The VP grid") -> GridGeometry:
    """Refuse a grid with degenerate columns (an end column collapsed into part of the width, a
    column tilted off the perpendicular, elements far off the axis): the mechanical model turns
    such elements into long, transverse contractile springs.

    Returns the :class:`GridGeometry`; raises :class:`InputError` naming every problem and the
    fix.
    """
    geo = grid_geometry(grid.positions_px, grid.row, grid.col, grid.axis_yx)
    probs = geo.problems()
    if probs:
        raise InputError(f"{what} has degenerate columns: " + "; ".join(probs) + ". " + GRID_FIX, param="particles")
    return geo


def make_grid(roi_polygon_yx, axis_yx, params: GridParams | None = None, *, pixel_size_um: float | None = None,
              shape_yx=None) -> ParticleGrid:
    """Virtual-particle grid inside an ROI, aligned with the tissue axis.

    Parameters
    ----------
    roi_polygon_yx : (K, 2) polygon [y, x] px (or 2 opposite rectangle corners).
    axis_yx : (2,) unit axis vector, or ``(left_yx, right_yx)`` pillar points.
    params : :class:`GridParams` (default 5 × 20, inset 5 px).
    pixel_size_um : µm/px, needed only with ``params.spacing_um``.
    shape_yx : image shape (Y, X); the ROI must overlap it and VPs keep ``inset_px`` from its
        border. Default: large enough for the ROI.

    Raises
    ------
    InputError : ROI outside the image, zero rows/cols, ROI too small for the grid.
    MetadataError : spacing in µm without a pixel size.
    """
    params = (params or GridParams()).validate()
    axis = resolve_axis(axis_yx)
    perp = perpendicular(axis)
    poly = as_polygon(roi_polygon_yx)
    if shape_yx is None:
        shape_yx = (int(np.ceil(poly[:, 0].max())) + 2, int(np.ceil(poly[:, 1].max())) + 2)
    poly = check_roi(poly, shape_yx)
    dist = _inset_distance(poly, shape_yx)
    inset = float(params.inset_px)
    inside_pix = np.argwhere(dist >= max(inset, 0.5))
    if inside_pix.shape[0] == 0:
        raise InputError(
            f"The ROI is too small for a grid with an inset of {inset:g} px from its edge "
            f"(largest inscribed distance {dist.max():.1f} px); draw a larger ROI or reduce the inset.",
            param=("roi", "grid.inset_px")
        )
    s_pix = inside_pix @ axis
    q_pix = inside_pix @ perp
    centre = inside_pix.mean(0)

    if params.spacing_um is not None:
        if pixel_size_um is None:
            raise MetadataError("A grid spacing in µm needs the pixel size (µm/px), which is unknown; give "
                                "pixel_size_um, or rows and cols instead of a spacing.", param="pixel_size_um")
        pixel_size_um = require_positive(pixel_size_um, param="pixel_size_um", what="pixel size (µm/px)",
                                         needed_by="A grid spacing in µm")
        h = float(params.spacing_um) / float(pixel_size_um)
        if h < 1.0:
            raise InputError(f"Grid spacing {params.spacing_um} µm is below one pixel ({h:.2f} px); use a larger spacing.",
                             param="grid.spacing_um")
        sc, qc = centre @ axis, centre @ perp
        ks = np.arange(np.floor((s_pix.min() - sc) / h), np.ceil((s_pix.max() - sc) / h) + 1)
        ls = np.arange(np.floor((q_pix.min() - qc) / h), np.ceil((q_pix.max() - qc) / h) + 1)
        K, L = np.meshgrid(ks, ls)  # L: rows (perp), K: cols (axis)
        pts = (centre[None, None] + ((K * h)[..., None]) * axis + ((L * h)[..., None]) * perp)
        ok = _sample(dist, pts) >= inset - 1.5
        ok[ok] = _exact_inset(pts[ok], poly, shape_yx) >= inset
        if not ok.any():
            raise InputError(
                f"No grid point with spacing {params.spacing_um} µm fits inside the ROI; use a smaller spacing.",
                param=("grid.spacing_um", "roi")
            )
        rows_idx, cols_idx = np.nonzero(ok)
        r0, c0 = rows_idx.min(), cols_idx.min()
        row = rows_idx - r0
        col = cols_idx - c0
        positions = pts[rows_idx, cols_idx]
        n_rows, n_cols = int(row.max()) + 1, int(col.max()) + 1
    else:
        rows, cols = int(params.rows), int(params.cols)
        step = 0.5
        s_fine = np.arange(s_pix.min(), s_pix.max() + step, step)
        q_lo_all = q_pix.min() - 2.0
        q_fine = np.arange(q_lo_all, q_pix.max() + 2.0 + step, 0.25)
        sc, qc = centre @ axis, centre @ perp
        base = centre - sc * axis - qc * perp  # point with s = 0, q = 0

        def extent(s, exact=False):
            line = base[None] + s * axis[None] + q_fine[:, None] * perp[None]
            ok = _sample(dist, line) >= (inset - 1.5 if exact else inset)
            if exact and ok.any():
                ok[ok] = _exact_inset(line[ok], poly, shape_yx) >= inset
            if not ok.any():
                return None
            # longest run of consecutive inside samples
            idx = np.flatnonzero(ok)
            breaks = np.flatnonzero(np.diff(idx) > 1)
            starts = np.r_[idx[0], idx[breaks + 1]]
            ends = np.r_[idx[breaks], idx[-1]]
            k = int(np.argmax(ends - starts))
            return q_fine[starts[k]], q_fine[ends[k]]

        ext = [extent(s) for s in s_fine]
        width = np.array([(e[1] - e[0]) if e is not None else -1.0 for e in ext])
        usable = width >= params.min_width_fraction * width.max() if rows > 1 else width >= 0
        if not usable.any():
            raise InputError("The ROI is too small for the grid; draw a larger ROI or reduce the inset.",
                             param=("roi", "grid.inset_px"))
        s_use = s_fine[usable]
        s_lo, s_hi = float(s_use.min()), float(s_use.max())
        # the distance transform is approximate (pixel centres): move the ends inwards until the
        # exact inset holds there with a usable width
        need = max(params.min_width_fraction * width.max() if rows > 1 else 0.0, float(rows - 1))

        def good(s):
            e = extent(s, exact=True)
            return e is not None and e[1] - e[0] >= need

        for _ in range(80):
            if s_hi <= s_lo or good(s_lo):
                break
            s_lo += 0.25
        for _ in range(80):
            if s_hi <= s_lo or good(s_hi):
                break
            s_hi -= 0.25
        if rows > 1 and cols > 1:
            s_lo, s_hi = _full_width_ends(s_lo, s_hi, cols, lambda s: extent(s, exact=True))
        if cols > 1 and (s_hi - s_lo) / (cols - 1) < 1.0:
            raise InputError(
                f"The ROI is too small for {cols} columns: the usable length along the axis is "
                f"{s_hi - s_lo:.1f} px (after a {inset:g} px inset), i.e. < 1 px between columns. "
                "Use fewer columns, a smaller inset or a larger ROI.", param=("grid.cols", "roi")
            )
        s_cols = np.linspace(s_lo, s_hi, cols) if cols > 1 else np.array([0.5 * (s_lo + s_hi)])
        positions, row, col = [], [], []
        min_row_gap = np.inf
        for j, s in enumerate(s_cols):
            e = extent(s, exact=True)
            if e is None:
                continue
            q0, q1 = e
            if rows > 1:
                min_row_gap = min(min_row_gap, (q1 - q0) / (rows - 1))
                qs = np.linspace(q0, q1, rows)
            else:
                qs = np.array([0.5 * (q0 + q1)])
            for i, q in enumerate(qs):
                positions.append(base + s * axis + q * perp)
                row.append(i)
                col.append(j)
        if not positions:
            raise InputError("The ROI is too small for the grid; draw a larger ROI or reduce the inset.",
                             param=("roi", "grid.inset_px"))
        if rows > 1 and min_row_gap < 1.0:
            raise InputError(
                f"The ROI is too narrow for {rows} rows (< 1 px between rows after a {inset:g} px inset); "
                "use fewer rows, a smaller inset or a larger ROI.", param=("grid.rows", "grid.inset_px", "roi")
            )
        positions = np.asarray(positions)
        row = np.asarray(row)
        col = np.asarray(col)
        n_rows, n_cols = rows, cols

    order = np.lexsort((col, row))
    positions, row, col = positions[order], row[order], col[order]
    grid = ParticleGrid(
        positions_px=positions, track_id=np.arange(len(row)), row=row, col=col,
        n_rows=n_rows, n_cols=n_cols, axis_yx=axis, params=params,
    )
    if params.spacing_um is None:
        probs = grid_geometry(positions, row, col, axis).problems()
        if probs:
            raise InputError(
                f"The ROI does not leave room for a regular {n_rows} x {n_cols} grid: " + "; ".join(probs)
                + ". Draw the ROI along the tissue edges with ends perpendicular to the pillar axis, or use "
                "fewer columns or rows.", param="roi"
            )
    return grid
