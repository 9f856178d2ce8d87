"""napari writers: a Tracks layer → the tidy tracks CSV (:mod:`napari_eht_vp.core.tracks`),
a Points layer (virtual particles, pillars) → a points CSV (px and µm, plus features)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np


def _csv_path(path) -> Path:
    p = Path(path)
    return p if p.suffix.lower() == ".csv" else p.with_suffix(".csv")


def write_tracks(path, data, attributes: dict) -> list[str]:
    """Write a Tracks layer as the tidy tracks CSV (one row per particle per frame).

    fps, µm/px, tissue axis and reference frame come from the layer metadata written by
    the plugin (µm/px may also come from the layer scale); ``row``, ``col`` and ``quality``
    from the features when present.
    """
    from ._layers import tracks_from_layer

    tracks = tracks_from_layer(
        data, attributes.get("features"), attributes.get("metadata"), attributes.get("scale"),
    )
    return [str(tracks.to_csv(_csv_path(path)))]


def write_points(path, data, attributes: dict) -> list[str]:
    """Write a Points layer as CSV: ``point, [frame,] y_px, x_px, y_um, x_um, <features>``."""
    from ..core.tracks import atomic_write_text
    import pandas as pd

    from ._layers import physical_from_layer, points_table

    _, px = physical_from_layer(attributes.get("metadata"), attributes.get("scale"))
    features = attributes.get("features")
    if features is not None and hasattr(features, "to_dict"):
        features = {k: np.asarray(v) for k, v in features.items()}
    table = points_table(data, features, px)
    buf = io.StringIO()
    pd.DataFrame(table).to_csv(buf, index=False, float_format="%.6f")
    return [str(atomic_write_text(_csv_path(path), buf.getvalue()))]
