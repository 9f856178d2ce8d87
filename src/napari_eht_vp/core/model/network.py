"""Geometry of the 2-D Hill-type spring network (nodes = virtual particles at rest).

The network follows the hiPSC-EHT virtual-particle model of the source study:

* **Nodes**: the VP grid at its rest positions (µm, image coordinates (y, x)), each with a
  grid ``row`` / ``col`` index. Grids may have holes (particles deleted by the user):
  elements are only built between existing neighbours.
* **Horizontal elements** ``(r, c)–(r, c+1)`` (along the tissue axis): Hill-type, an active
  contractile element ∥ a linear spring (∥ an optional dashpot).
* **Vertical** ``(r, c)–(r+1, c)`` and **diagonal** ``(r, c)–(r+1, c±1)`` elements: passive
  linear springs.
* **Connectors**: the first and the last node of every row is joined by a passive linear spring
  to the left / right pillar node. Their stiffness is ``E·A/L0`` with the row's cross-section
  ``A`` and the node–pillar rest distance ``L0`` – i.e. the tissue between the last particle and
  the pillar is treated as one more passive tissue element of that length.
* **Pillar nodes**: two extra nodes (index ``n_nodes`` = left, ``n_nodes + 1`` = right) at the
  pillar tops, each held to its rest position by a linear spring of the pillar stiffness.
  A pillar top is a rigid disc of radius ``pillar_radius_um`` (default 0: a point) that
  translates with its node. Each connector attaches to the rim point of its row — the rim
  point at the row's perpendicular offset on the side facing the tissue (rows beyond the
  radius attach at the top/bottom of the rim) — so connectors span only the deformable
  tissue between the last particle and the pillar, and stay parallel to the axis.

Cross-sections: ``A = thickness × w`` where ``w`` is the tributary width of the element
perpendicular to it (µm):

* horizontal elements and connectors: the width share of their row (half the distance to the
  row above plus half the distance to the row below; an edge row gets the full spacing to its
  neighbour, so that a uniform grid gives every row the same share);
* vertical elements: the length share of their column (same rule along the axis);
* diagonal elements: a quadrilateral cell ``dx × dy`` holds two diagonals; each gets half the
  cell width perpendicular to it, ``w = dx·dy / (2·L0)``.

The geometry is stored here; material parameters (E, thickness, drag, pillar stiffness, effects)
live in :class:`~napari_eht_vp.core.model.params.ModelParams` and are combined in
:func:`~napari_eht_vp.core.model.integrate.simulate`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError
from ..tracks import Tracks, axis_from_points, perpendicular

#: element kinds (values of :attr:`Network.element_kind`)
HORIZONTAL, VERTICAL, DIAGONAL, CONNECTOR = 0, 1, 2, 3
KIND_NAMES = {HORIZONTAL: "horizontal", VERTICAL: "vertical", DIAGONAL: "diagonal", CONNECTOR: "connector"}


def _shares(coords: np.ndarray) -> np.ndarray:
    """Tributary widths of sorted 1-D coordinates: mean of the adjacent spacings."""
    coords = np.asarray(coords, float)
    if coords.size < 2:
        return np.full(coords.size, np.nan)
    gaps = np.diff(coords)
    left = np.concatenate([gaps[:1], gaps])
    right = np.concatenate([gaps, gaps[-1:]])
    return 0.5 * (left + right)


@dataclasses.dataclass
class Network:
    """A spring network between two pillars.

    Attributes
    ----------
    positions_um : (N, 2) rest positions of the tissue nodes, (y, x) µm.
    row, col : (N,) grid indices of the nodes.
    node_id : (N,) identifiers (track ids of the virtual particles).
    axis_yx : (2,) unit vector of the tissue axis, left → right pillar.
    pillar_left_um, pillar_right_um : (2,) rest positions of the pillar tops, (y, x) µm.
    element_i, element_j : (E,) node indices of each element; pillar nodes are ``N`` (left)
        and ``N + 1`` (right).
    element_kind : (E,) one of HORIZONTAL, VERTICAL, DIAGONAL, CONNECTOR.
    element_row : (E,) grid row of the element (upper row for vertical/diagonal elements).
    element_rank : (E,) rank of that row from the top (0 = top row, smallest perpendicular
        coordinate); used by ``activation_scale_rows``.
    rest_length_um : (E,) rest length L0 (µm).
    width_um : (E,) tributary width w (µm); cross-section = thickness × w.
    rest_vector_um : (E, 2) rest vector of each element (y, x) µm, from node i to node j (for
        connectors: to the attachment point on the pillar rim). Element vectors at
        displacement U are ``rest_vector_um + U[j] − U[i]`` (rigid, translating pillar tops).
    pillar_radius_um : radii (left, right) of the rigid pillar tops (µm) used for the attachment points.
    """

    positions_um: np.ndarray
    row: np.ndarray
    col: np.ndarray
    node_id: np.ndarray
    axis_yx: np.ndarray
    pillar_left_um: np.ndarray
    pillar_right_um: np.ndarray
    element_i: np.ndarray
    element_j: np.ndarray
    element_kind: np.ndarray
    element_row: np.ndarray
    element_rank: np.ndarray
    rest_length_um: np.ndarray
    width_um: np.ndarray
    rest_vector_um: np.ndarray | None = None
    pillar_radius_um: np.ndarray | float = 0.0

    def __post_init__(self):
        if self.rest_vector_um is None:
            x0 = self.all_positions_um
            self.rest_vector_um = x0[self.element_j] - x0[self.element_i]

    # ------------------------------------------------------------------ sizes
    @property
    def n_nodes(self) -> int:
        """Number of tissue nodes N (the pillar nodes are not counted)."""
        return int(self.positions_um.shape[0])

    @property
    def n_elements(self) -> int:
        return int(self.element_i.size)

    @property
    def n_rows(self) -> int:
        return int(np.unique(self.row).size)

    @property
    def n_cols(self) -> int:
        return int(np.unique(self.col).size)

    @property
    def perp_yx(self) -> np.ndarray:
        return perpendicular(self.axis_yx)

    @property
    def all_positions_um(self) -> np.ndarray:
        """(N + 2, 2) rest positions of all nodes: tissue nodes, left pillar, right pillar."""
        return np.vstack([self.positions_um, self.pillar_left_um[None], self.pillar_right_um[None]])

    @property
    def pillar_nodes(self) -> np.ndarray:
        return np.array([self.n_nodes, self.n_nodes + 1])

    def local_coordinates(self, points_yx_um=None) -> tuple[np.ndarray, np.ndarray]:
        """Axial and perpendicular coordinates (µm) of points (default: the nodes),
        measured from the midpoint between the pillars."""
        p = self.positions_um if points_yx_um is None else np.asarray(points_yx_um, float)
        mid = 0.5 * (self.pillar_left_um + self.pillar_right_um)
        d = p - mid
        return d @ self.axis_yx, d @ self.perp_yx

    def element_midpoints_um(self) -> np.ndarray:
        """(E, 2) rest midpoints of the elements (µm)."""
        allp = self.all_positions_um
        return 0.5 * (allp[self.element_i] + allp[self.element_j])

    def summary(self) -> dict:
        """Small JSON-able description (sizes and element counts)."""
        counts = {KIND_NAMES[k]: int(np.sum(self.element_kind == k)) for k in KIND_NAMES}
        return {
            "n_nodes": self.n_nodes, "n_rows": self.n_rows, "n_cols": self.n_cols,
            "n_elements": self.n_elements, "elements": counts,
            "axis_yx": self.axis_yx.tolist(),
            "pillar_left_um": self.pillar_left_um.tolist(), "pillar_right_um": self.pillar_right_um.tolist(),
        }

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_grid(
        cls, positions_um, row, col, axis_yx=None, pillar_left_um=None, pillar_right_um=None,
        node_id=None, row_width_um: float | None = None, pillar_radius_um: float = 0.0,
    ) -> "Network":
        """Build the network from grid nodes at rest.

        Parameters
        ----------
        positions_um : (N, 2) rest positions (y, x) µm.
        row, col : (N,) integer grid indices (holes allowed, duplicates not). Rows/columns that
            hold no node at all (a subsampled grid, e.g. columns 0, 2, 4, …) are skipped, i.e.
            neighbours are the next existing row/column; single missing nodes stay holes.
        axis_yx : (2,) tissue axis; default: from the pillars.
        pillar_left_um, pillar_right_um : (2,) pillar-top rest positions (µm); required.
        node_id : (N,) identifiers (default 0..N-1).
        row_width_um : tributary width (µm) of a row when the grid has a single row (default:
            the mean column spacing). Ignored for grids with two or more rows.
        pillar_radius_um : radius of the rigid pillar tops (µm), or (left, right); connectors
            attach on the rims (see the module docs). 0 = attach at the pillar centres.
        """
        pos = np.asarray(positions_um, float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 2:
            raise InputError(f"Network: positions_um must have shape (N, 2) with N >= 2, got {pos.shape}.",
                             param="particles")
        if not np.all(np.isfinite(pos)):
            raise InputError("Network: positions_um contains NaN/inf; remove those particles first.", param="particles")
        n = pos.shape[0]
        row = np.asarray(row).reshape(-1)
        col = np.asarray(col).reshape(-1)
        if row.size != n or col.size != n:
            raise InputError("Network: row and col must have one entry per node.", param="particles")
        if np.any(row < 0) or np.any(col < 0) or not np.all(np.mod(row, 1) == 0) or not np.all(np.mod(col, 1) == 0):
            raise InputError(
                "Network: every node needs a non-negative integer grid row/col (particles not on a grid "
                "cannot be connected); re-create the VP grid.", param="particles"
            )
        row = row.astype(int)
        col = col.astype(int)
        if pillar_left_um is None or pillar_right_um is None:
            raise InputError("Network: both pillar positions (pillar_left_um, pillar_right_um) are required.",
                             param="pillars")
        pl = np.asarray(pillar_left_um, float).reshape(2)
        pr = np.asarray(pillar_right_um, float).reshape(2)
        axis = axis_from_points(pl, pr) if axis_yx is None else np.asarray(axis_yx, float).reshape(2)
        na = float(np.hypot(*axis))
        if not np.isfinite(na) or na == 0:
            raise InputError("Network: axis_yx must be a non-zero vector.")
        axis = axis / na
        perp = perpendicular(axis)
        node_id = np.arange(n) if node_id is None else np.asarray(node_id).reshape(n).astype(int)

        # grid rows/columns without any node (e.g. a subsampled grid) are skipped: neighbours are
        # the next *existing* row/column; single missing nodes remain holes
        row_u, row_c = np.unique(row, return_inverse=True)
        col_u, col_c = np.unique(col, return_inverse=True)
        row_c = row_c.reshape(-1)
        col_c = col_c.reshape(-1)
        # lookup table (compact row, compact col) -> node index
        R, C = int(row_u.size), int(col_u.size)
        table = np.full((R, C), -1, dtype=int)
        flat = row_c * C + col_c
        if np.unique(flat).size != n:
            raise InputError("Network: two nodes share the same (row, col); each grid cell holds one particle.",
                             param="particles")
        table[row_c, col_c] = np.arange(n)

        mid = 0.5 * (pl + pr)
        a_coord = (pos - mid) @ axis
        p_coord = (pos - mid) @ perp

        # per-row perpendicular coordinate and width share, per-column axial share (compact indices)
        rows_present = np.arange(R)
        row_p = np.bincount(row_c, weights=p_coord, minlength=R) / np.bincount(row_c, minlength=R)
        order = np.argsort(row_p)
        rank_of_row = np.full(R, -1)
        rank_of_row[rows_present[order]] = np.arange(rows_present.size)
        cols_present = np.arange(C)
        col_a = np.bincount(col_c, weights=a_coord, minlength=C) / np.bincount(col_c, minlength=C)
        corder = np.argsort(col_a)
        col_share = np.full(C, np.nan)
        col_share[cols_present[corder]] = _shares(col_a[corder])
        if cols_present.size < 2:
            raise InputError("Network: the grid needs at least two columns along the tissue axis.", param="particles")
        row_share = np.full(R, np.nan)
        if rows_present.size >= 2:
            row_share[rows_present[order]] = _shares(row_p[order])
        else:
            w = float(np.nanmean(np.abs(np.diff(np.sort(col_a))))) if row_width_um is None else float(row_width_um)
            row_share[rows_present] = w
        if np.any(row_share[rows_present] <= 0) or np.any(col_share[cols_present] <= 0):
            raise InputError("Network: grid rows/columns are not ordered in space (zero or negative spacing).",
                             param="particles")

        ei, ej, kind, erow = [], [], [], []

        def pairs(dr, dc, k):
            r0 = np.arange(max(0, -dr), R - max(0, dr))
            c0 = np.arange(max(0, -dc), C - max(0, dc))
            if r0.size == 0 or c0.size == 0:
                return
            rr, cc = np.meshgrid(r0, c0, indexing="ij")
            a = table[rr, cc]
            b = table[rr + dr, cc + dc]
            ok = (a >= 0) & (b >= 0)
            ei.append(a[ok])
            ej.append(b[ok])
            kind.append(np.full(int(ok.sum()), k))
            erow.append(np.minimum(rr, rr + dr)[ok])

        pairs(0, 1, HORIZONTAL)
        pairs(1, 0, VERTICAL)
        pairs(1, 1, DIAGONAL)
        pairs(1, -1, DIAGONAL)
        # connectors: first / last existing node of every row
        first, last = [], []
        for r in rows_present:
            idx = np.flatnonzero(row_c == r)
            first.append(idx[np.argmin(a_coord[idx])])
            last.append(idx[np.argmax(a_coord[idx])])
        first, last = np.array(first), np.array(last)
        ei += [first, last]
        ej += [np.full(first.size, n), np.full(last.size, n + 1)]
        kind += [np.full(first.size, CONNECTOR), np.full(last.size, CONNECTOR)]
        erow += [row_c[first], row_c[last]]

        ei = np.concatenate(ei).astype(int)
        ej = np.concatenate(ej).astype(int)
        kind = np.concatenate(kind).astype(int)
        erow = np.concatenate(erow).astype(int)
        allp = np.vstack([pos, pl[None], pr[None]])
        d = allp[ej] - allp[ei]
        R_lr = np.broadcast_to(np.asarray(0.0 if pillar_radius_um is None else pillar_radius_um, float), (2,)).copy()
        if np.any(R_lr < 0) or R_lr.sum() >= float(np.hypot(*(pr - pl))):
            raise InputError("Network: pillar_radius_um must be >= 0 and the two radii less than the pillar distance.",
                             param="pillar_radius_um")
        if np.any(R_lr > 0):
            conn = kind == CONNECTOR
            R_p = np.where(ej[conn] == n, R_lr[0], R_lr[1])  # radius of each connector's pillar
            centre = np.where((ej[conn] == n)[:, None], pl[None], pr[None])
            inward = np.where(ej[conn] == n, 1.0, -1.0)[:, None] * axis[None]
            off = np.clip((pos[ei[conn]] - centre) @ perp, -R_p, R_p)
            attach = centre + np.sqrt(np.maximum(R_p**2 - off**2, 0.0))[:, None] * inward + off[:, None] * perp[None]
            d[conn] = attach - pos[ei[conn]]
            if np.any((d[conn] * inward).sum(axis=1) >= 0):  # the rim must lie beyond the end particle
                raise InputError(
                    "Network: some end particles lie on or inside a pillar top (radii "
                    f"{R_lr[0]:.3g}, {R_lr[1]:.3g} µm); move them into the tissue or use a smaller pillar radius.",
                    param=("particles", "pillar_radius_um"))
        L0 = np.hypot(d[:, 0], d[:, 1])
        if np.any(L0 <= 0):
            raise InputError("Network: two connected nodes (or a node and a pillar) coincide at rest.",
                             param=("particles", "pillars"))

        width = np.empty(ei.size)
        h = (kind == HORIZONTAL) | (kind == CONNECTOR)
        width[h] = row_share[erow[h]]
        v = kind == VERTICAL
        width[v] = col_share[col_c[ei[v]]]
        dg = kind == DIAGONAL
        dx = np.abs(d[dg] @ axis)
        dy = np.abs(d[dg] @ perp)
        width[dg] = dx * dy / (2.0 * L0[dg])

        return cls(
            positions_um=pos, row=row, col=col, node_id=node_id, axis_yx=axis,
            pillar_left_um=pl, pillar_right_um=pr, element_i=ei, element_j=ej, element_kind=kind,
            element_row=row_u[erow], element_rank=rank_of_row[erow], rest_length_um=L0, width_um=width,
            rest_vector_um=d, pillar_radius_um=R_lr,
        )

    @classmethod
    def rectangular(
        cls, rows: int, cols: int, length_um: float, width_um: float, pillar_gap_um: float | None = None,
        origin_yx_um=(0.0, 0.0),
    ) -> "Network":
        """A regular ``rows × cols`` grid over a ``length_um × width_um`` strip along +x.

        The strip's top-left corner is ``origin_yx_um``. Columns span the full length (first
        and last column at the strip ends); rows sit at the centres of ``rows`` equal bands, so
        every row carries ``width_um / rows``. The pillars lie on the centre line, centred on the
        strip, ``pillar_gap_um`` apart (default: length + 2 column spacings, i.e. one spacing
        beyond each end).
        """
        rows, cols = int(rows), int(cols)
        if rows < 1 or cols < 2:
            raise InputError(f"Network.rectangular: need rows >= 1 and cols >= 2 (got {rows} × {cols}).",
                             param=("rows", "cols"))
        if not (length_um > 0 and width_um > 0):
            raise InputError("Network.rectangular: length_um and width_um must be > 0.", param=("length_um", "width_um"))
        dx = length_um / (cols - 1)
        gap = length_um + 2 * dx if pillar_gap_um is None else float(pillar_gap_um)
        if gap <= length_um:
            raise InputError(
                f"Network.rectangular: pillar_gap_um ({gap}) must exceed the strip length ({length_um}) "
                "so that the connectors to the pillars have a positive length.", param="pillar_gap_um"
            )
        y0, x0 = float(origin_yx_um[0]), float(origin_yx_um[1])
        r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
        y = y0 + (r + 0.5) * (width_um / rows)
        x = x0 + c * dx
        pos = np.column_stack([y.ravel(), x.ravel()])
        yc = y0 + 0.5 * width_um
        xc = x0 + 0.5 * length_um
        return cls.from_grid(
            pos, r.ravel(), c.ravel(), axis_yx=(0.0, 1.0), pillar_left_um=(yc, xc - gap / 2),
            pillar_right_um=(yc, xc + gap / 2), row_width_um=width_um / rows,
        )

    @classmethod
    def from_tracks(cls, tracks: Tracks, pillars_px: dict, row_width_um: float | None = None,
                    pillar_radius_px=None) -> "Network":
        """Network at the rest frame of measured tracks.

        ``pillars_px`` is ``summary["pillars"]``: ``{"left": [[y, x], ...], "right": [[y, x], ...]}``
        in px at rest (several points per pillar are averaged). Rest positions are the tracks'
        ``reference_frame``; µm = px · ``tracks.pixel_size_um``. ``pillar_radius_px`` (px; a
        number, (left, right) or {"left": r, "right": r}) makes the connectors attach on the
        rims of the pillar tops (see the module docs).
        """
        if not isinstance(pillars_px, dict) or "left" not in pillars_px or "right" not in pillars_px:
            raise InputError(
                "Network.from_tracks: pillars must be {'left': [[y, x], ...], 'right': [[y, x], ...]} (px); "
                "mark both pillars first.", param="pillars"
            )
        px = float(tracks.pixel_size_um)

        def centre(points, name):
            p = np.asarray(points, float).reshape(-1, 2)
            if p.size == 0 or not np.all(np.isfinite(p)):
                raise InputError(f"Network.from_tracks: the {name} pillar has no valid point; mark it first.",
                                 param="pillars")
            return p.mean(axis=0) * px

        pl, pr = centre(pillars_px["left"], "left"), centre(pillars_px["right"], "right")
        rest = tracks.positions_px[tracks.reference_frame] * px
        radius = _radius_pair(pillar_radius_px) * px
        if np.any(radius > 0):
            # measured particles may sit close to a pillar: keep every rim behind the end particles
            a = (pr - pl) / np.hypot(*(pr - pl))
            reach = np.array([np.min((rest - pl) @ a), np.min((pr - rest) @ a)])
            radius = np.clip(radius, 0.0, 0.9 * np.maximum(reach, 0.0))
        return cls.from_grid(
            rest, tracks.row, tracks.col, axis_yx=tracks.axis_yx, pillar_left_um=pl, pillar_right_um=pr,
            node_id=tracks.track_id, row_width_um=row_width_um,
            pillar_radius_um=radius,
        )

    @classmethod
    def from_run(cls, run, pillar_rim: bool = False) -> "Network":
        """Network of a run folder (:class:`~napari_eht_vp.core.rundir.RunData`): the VP grid of its
        tracks and the pillar points. ``pillar_rim``: attach the connectors on the pillar-top
        rims measured by ``eht-vp track`` (``summary["pillar_tracking"]["edge_radius_px"]``)
        instead of the pillar centres (the closed loop's default, ``FitOptions.pillar_rim``)."""
        pillars, radius = run_pillars(run, pillar_rim)
        return cls.from_tracks(run.tracks, pillars, pillar_radius_px=radius)


def run_pillars(run, pillar_rim: bool = False):
    """(``summary["pillars"]``, rim radii px or None) of a run folder, for :meth:`Network.from_tracks`."""
    pillars = run.summary.get("pillars")
    if not pillars or "left" not in pillars or "right" not in pillars:
        raise InputError(
            f"{run.path}: summary.json has no pillar positions ('pillars': {{left, right}}); "
            "the model needs them to attach the tissue. Re-run 'eht-vp track' with pillar points.", param="pillars"
        )
    radius = (run.summary.get("pillar_tracking") or {}).get("edge_radius_px") if pillar_rim else None
    return pillars, radius


def _radius_pair(r) -> np.ndarray:
    """(left, right) radii from None, a number, a pair or a {"left", "right"} dict."""
    if r is None:
        return np.zeros(2)
    if isinstance(r, dict):
        return np.array([float(r.get("left") or 0.0), float(r.get("right") or 0.0)])
    return np.broadcast_to(np.asarray(r, float), (2,)).copy()
