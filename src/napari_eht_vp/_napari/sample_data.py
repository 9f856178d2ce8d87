"""napari sample data: a small synthetic contracting EHT with known ground truth.

Generated on the fly by :func:`napari_eht_vp.core.synthetic.sample_recording` (no files
needed); the image layer is scaled to µm and carries fps and µm/px in its metadata, and a
pillar Points layer marks the two pillar tops at rest.
"""

from __future__ import annotations


def make_sample_data():
    """Layer data for File ▸ Open Sample ▸ EHT virtual particles."""
    from ..core.synthetic import sample_recording

    return sample_layers(sample_recording())


def sample_layers(rec):
    """Image + pillar layer data for a :class:`~napari_eht_vp.core.synthetic.SyntheticRecording`."""
    from ._layers import pillar_layer_data, video_layer_data, with_meta

    data, kwargs, kind = video_layer_data(rec.video, name="synthetic EHT")
    kwargs["metadata"] = with_meta(kwargs["metadata"], synthetic=rec.params.to_dict())
    pillars = pillar_layer_data(rec.params.pillar_points(), rec.pixel_size_um)
    return [(data, kwargs, kind), pillars]
