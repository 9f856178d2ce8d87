"""Exception types of napari-eht-vp.

Every error a user can cause (bad file, bad ROI, missing metadata, ...) is raised as a
subclass of :class:`EHTError`, with a message that names the problem and how to fix it.
"""

from __future__ import annotations


class EHTError(Exception):
    """Base class for all errors raised deliberately by napari-eht-vp."""


class VideoReadError(EHTError):
    """A recording could not be read (unknown format, corrupt, wrong shape, too few frames)."""

    def __init__(self, path, problem: str, fix: str | None = None):
        self.path = str(path)
        self.problem = problem
        self.fix = fix
        msg = f"{self.path}: {problem}"
        if fix:
            msg += f" {fix}"
        super().__init__(msg)


class MetadataError(EHTError):
    """A physical quantity (fps, pixel size, stiffness) is needed but unknown."""


class InputError(EHTError, ValueError):
    """User-supplied geometry or parameters are invalid (ROI, grid, pillar points, ...)."""
