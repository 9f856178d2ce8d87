"""Re-tracking of edited virtual particles from a cached flow (pure functions, no Qt).

When the user moves, adds or deletes points in the particle layer, only those particles
change: :func:`diff_particles` finds them by id, and :func:`apply_particle_edits` re-tracks
moved and added particles with :func:`napari_eht_vp.core.tracking.retrack` from the
:class:`~napari_eht_vp.core.tracking.FlowCache` of the last run (no flow recomputed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

#: a particle counts as moved when its rest position changed by more than this (px)
MOVE_TOL_PX = 1e-6


@dataclasses.dataclass
class ParticleEdits:
    """Differences between the particle layer and the tracked particles (by track id)."""

    moved: np.ndarray  # ids whose rest position changed
    added: np.ndarray  # ids not tracked yet
    removed: np.ndarray  # tracked ids no longer in the layer

    @property
    def empty(self) -> bool:
        return not (self.moved.size or self.added.size or self.removed.size)


def diff_particles(tracks, ids, positions_px) -> ParticleEdits:
    """Compare the layer's particles (ids, rest positions px) with ``tracks`` (rest = the
    reference frame)."""
    ids = np.asarray(ids, int)
    pos = np.asarray(positions_px, float).reshape(-1, 2)
    rest = tracks.positions_px[tracks.reference_frame]
    index = {int(t): j for j, t in enumerate(tracks.track_id)}
    moved, added = [], []
    for i, tid in enumerate(ids):
        j = index.get(int(tid))
        if j is None:
            added.append(int(tid))
        elif np.max(np.abs(rest[j] - pos[i])) > MOVE_TOL_PX:
            moved.append(int(tid))
    removed = sorted(set(index) - set(int(t) for t in ids))
    return ParticleEdits(np.asarray(moved, int), np.asarray(added, int), np.asarray(removed, int))


def apply_particle_edits(tracks, cache, ids, positions_px, row, col, progress=None):
    """New :class:`Tracks` after the user's edits, and the :class:`ParticleEdits`.

    Unchanged particles keep their positions and quality exactly; moved and added ones are
    re-tracked from ``cache``. Their quality score is not re-measured (that needs the image
    data): a moved particle keeps its previous quality, an added one gets the median quality
    of its four nearest tracked neighbours.
    """
    from ...core.tracking import retrack

    ids = np.asarray(ids, int)
    pos = np.asarray(positions_px, float).reshape(-1, 2)
    edits = diff_particles(tracks, ids, pos)
    if edits.empty:
        return tracks, edits
    if progress:
        progress(0, 1, f"re-tracking {edits.moved.size + edits.added.size} particle(s)")
    index = {int(t): j for j, t in enumerate(tracks.track_id)}
    redo = np.concatenate([edits.moved, edits.added]).astype(int)
    where = {int(t): i for i, t in enumerate(ids)}
    new_pos = retrack(cache, pos[[where[t] for t in redo]]) if redo.size else np.zeros((tracks.n_frames, 0, 2))
    T = tracks.n_frames
    out_pos = np.empty((T, ids.size, 2))
    out_q = np.empty(ids.size)
    rest_old = tracks.positions_px[tracks.reference_frame]
    redo_col = {int(t): k for k, t in enumerate(redo)}
    for i, tid in enumerate(ids):
        tid = int(tid)
        if tid in redo_col:
            out_pos[:, i] = new_pos[:, redo_col[tid]]
            if tid in index:
                out_q[i] = tracks.quality[index[tid]]
            else:
                d = np.hypot(*(rest_old - pos[i]).T)
                near = np.argsort(d)[:4]
                out_q[i] = float(np.median(tracks.quality[near])) if near.size else 1.0
        else:
            out_pos[:, i] = tracks.positions_px[:, index[tid]]
            out_q[i] = tracks.quality[index[tid]]
    new = dataclasses.replace(tracks, positions_px=out_pos, track_id=ids, row=np.asarray(row, int),
                              col=np.asarray(col, int), quality=out_q)
    return new, edits
