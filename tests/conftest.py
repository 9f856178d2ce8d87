"""Shared pytest fixtures for napari-eht-vp.

``shared_data``: the real-data folder ``<repo>/../shared/data`` (read-only), or a skip with
the reason when it is absent (e.g. a fresh clone without the shared folder).
"""

from __future__ import annotations

from pathlib import Path

import pytest

#: <repo>/../shared/data
SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ``<repo>/../shared/data``; skips the test when the folder is missing."""
    path = SHARED_DATA.resolve()
    if not path.is_dir():
        pytest.skip(f"real data folder {path} is absent (place the shared data beside the checkout)")
    return path
