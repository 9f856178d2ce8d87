"""Fixtures for the model tests."""

import pytest

from napari_eht_vp.core.model import Network


@pytest.fixture
def strip():
    """The study-like 5 × 20 network over a 1000 × 300 µm strip."""
    return Network.rectangular(5, 20, 1000.0, 300.0)
