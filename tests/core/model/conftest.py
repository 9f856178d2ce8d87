"""Shared helpers for the model tests."""

import numpy as np
import pytest

from napari_eht_vp.core.model import Network


class ConstantTension:
    """Active tension that is constant (kPa) for t >= onset_s; a plain tension source."""

    def __init__(self, tension_kPa=1.0, onset_s=0.0):
        self.value = float(tension_kPa)
        self.onset_s = float(onset_s)

    def tension_kPa(self, t_s, delay_s=0.0):
        t = np.asarray(t_s, float) - np.asarray(delay_s, float)
        return np.where(t >= self.onset_s, self.value, 0.0)


@pytest.fixture
def strip():
    """The study-like 5 × 20 network over a 1000 × 300 µm strip."""
    return Network.rectangular(5, 20, 1000.0, 300.0)
