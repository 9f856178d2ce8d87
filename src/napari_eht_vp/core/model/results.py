"""Simulation output (:class:`SimResult`) and its conversion to tracks / force traces."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import MetadataError, require_positive
from ..rundir import ForceTrace
from ..tracks import Tracks


@dataclasses.dataclass
class SimResult:
    """Simulated motion of the network on the requested time base.

    Attributes
    ----------
    time_s : (T,) output times (s).
    positions_um : (T, N, 2) tissue-node positions (y, x) µm as they appear in the image
        (mechanical motion + ``rigid_drift``).
    pillar_displacement_um : (T, 2, 2) pillar-top displacement from rest, ``[:, 0]`` left,
        ``[:, 1]`` right, (dy, dx) µm, as seen in the image (incl. drift).
    deflection_left_um, deflection_right_um : (T,) pillar deflection along the axis as a pillar
        tracker would measure it in the image, inward positive (left: +axis, right: −axis). Equal
        to the mechanical deflection unless ``rigid_drift`` is on (then the drift's axial
        component is included, +drift·axis on the left, −drift·axis on the right).
    force_left_uN, force_right_uN : (T,) k·deflection (µN), i.e. what the measurement pipeline
        reports; ``force_uN`` their mean. The true mechanical forces are
        ``mechanical_force_left_uN`` / ``mechanical_force_right_uN`` (identical without drift).
    element_active_force_uN : (T, E) active Hill tension per element (µN).
    element_passive_force_uN : (T, E) elastic tension per element (µN, incl. strain stiffening).
    element_viscous_force_uN : (T, E) dashpot tension per element (µN; zeros without dashpots).
        The three element forces are None when simulated with ``element_forces=False``.
    drift_um : (T, 2) rigid drift (y, x) µm added to all observed positions.
    stiffness_left_uN_per_um, stiffness_right_uN_per_um : pillar stiffnesses for a load at the
        tracked top (µN/µm; the nominal ones × ``pillar_asymmetry``).
    network, params : what was simulated.
    info : integrator statistics (steps, Newton iterations, factorisations, dt).
    top_gain : (2,) tracked-top deflection / deflection of the point where the tissue pulls
        (left, right); 1 unless ``attachment_height`` < 1 (cantilever: (3 − h)/(2h)).
    attachment_stiffness_uN_per_um : (2,) pillar stiffness felt by the tissue at its attachment
        point (µN/µm; k/h³); equal to the stiffnesses above without ``attachment_height``.

    The pillar tops in ``pillar_displacement_um`` and the deflections are what a tracker of the
    pillar tops sees; :attr:`attachment_displacement_um` is where the tissue pulls.
    """

    time_s: np.ndarray
    positions_um: np.ndarray
    pillar_displacement_um: np.ndarray
    deflection_left_um: np.ndarray
    deflection_right_um: np.ndarray
    force_left_uN: np.ndarray
    force_right_uN: np.ndarray
    element_active_force_uN: np.ndarray
    element_passive_force_uN: np.ndarray
    element_viscous_force_uN: np.ndarray
    drift_um: np.ndarray
    stiffness_left_uN_per_um: float
    stiffness_right_uN_per_um: float
    network: object
    params: object
    info: dict = dataclasses.field(default_factory=dict)
    top_gain: np.ndarray = dataclasses.field(default_factory=lambda: np.ones(2))
    attachment_stiffness_uN_per_um: np.ndarray | None = None

    def __post_init__(self):
        self.top_gain = np.asarray(self.top_gain, float).reshape(2)
        if self.attachment_stiffness_uN_per_um is None:
            self.attachment_stiffness_uN_per_um = np.array([self.stiffness_left_uN_per_um,
                                                            self.stiffness_right_uN_per_um], float)

    @property
    def force_uN(self) -> np.ndarray:
        """Tissue force: mean of the two pillar forces (µN)."""
        return 0.5 * (self.force_left_uN + self.force_right_uN)

    @property
    def n_frames(self) -> int:
        return int(self.time_s.size)

    @property
    def displacement_um(self) -> np.ndarray:
        """(T, N, 2) observed node displacement from rest (µm)."""
        return self.positions_um - self.network.positions_um[None]

    @property
    def mechanical_displacement_um(self) -> np.ndarray:
        """(T, N, 2) node displacement from rest without the rigid drift (µm)."""
        return self.displacement_um - self.drift_um[:, None, :]

    def split(self, vec_yx) -> tuple[np.ndarray, np.ndarray]:
        """Components of (…, 2) vectors along the tissue axis and perpendicular to it."""
        return vec_yx @ self.network.axis_yx, vec_yx @ self.network.perp_yx

    @property
    def mechanical_deflection_left_um(self) -> np.ndarray:
        """(T,) left pillar deflection without the rigid drift (µm, inward positive)."""
        return self.deflection_left_um - self.drift_um @ self.network.axis_yx

    @property
    def mechanical_deflection_right_um(self) -> np.ndarray:
        """(T,) right pillar deflection without the rigid drift (µm, inward positive)."""
        return self.deflection_right_um + self.drift_um @ self.network.axis_yx

    @property
    def mechanical_force_left_uN(self) -> np.ndarray:
        """(T,) true force on the left pillar (µN): attachment stiffness × attachment deflection."""
        k, g = self.attachment_stiffness_uN_per_um[0], self.top_gain[0]
        return k / g * self.mechanical_deflection_left_um

    @property
    def mechanical_force_right_uN(self) -> np.ndarray:
        """(T,) true force on the right pillar (µN): attachment stiffness × attachment deflection."""
        k, g = self.attachment_stiffness_uN_per_um[1], self.top_gain[1]
        return k / g * self.mechanical_deflection_right_um

    @property
    def mechanical_pillar_displacement_um(self) -> np.ndarray:
        """(T, 2, 2) pillar-top displacement without the drift (µm)."""
        return self.pillar_displacement_um - self.drift_um[:, None, :]

    @property
    def attachment_displacement_um(self) -> np.ndarray:
        """(T, 2, 2) displacement of the points where the tissue pulls on the pillars, without the
        drift (µm); the pillar tops' divided by :attr:`top_gain`."""
        return self.mechanical_pillar_displacement_um / self.top_gain[None, :, None]

    def to_tracks(self, pixel_size_um: float, fps: float | None = None) -> Tracks:
        """Node trajectories as :class:`Tracks` (µm → px with ``pixel_size_um``; frame 0 = rest).

        ``fps`` defaults to the output time base (which must then be uniform).
        """
        pixel_size_um = require_positive(pixel_size_um, param="pixel_size_um", what="pixel size (µm/px)",
                                         needed_by="SimResult.to_tracks")
        if fps is None:
            dt = np.diff(self.time_s)
            if dt.size == 0 or not np.allclose(dt, dt[0], rtol=1e-6):
                raise MetadataError("SimResult.to_tracks needs the frame rate: the output times are not "
                                    "uniformly spaced, so pass fps (frames/s).", param="fps")
            fps = 1.0 / float(dt[0])
        fps = require_positive(fps, param="fps", what="frame rate (frames/s)", needed_by="SimResult.to_tracks")
        net = self.network
        return Tracks(
            positions_px=self.positions_um / float(pixel_size_um), track_id=net.node_id, row=net.row, col=net.col,
            fps=float(fps), pixel_size_um=float(pixel_size_um), axis_yx=net.axis_yx, reference_frame=0,
        )

    def to_force(self) -> ForceTrace:
        """Pillar deflections (µm, inward positive) and forces (µN) as a :class:`ForceTrace`."""
        return ForceTrace(
            time_s=self.time_s, deflection_left_um=self.deflection_left_um,
            deflection_right_um=self.deflection_right_um,
            stiffness_left_uN_per_um=self.stiffness_left_uN_per_um,
            stiffness_right_uN_per_um=self.stiffness_right_uN_per_um,
            force_left_uN=self.force_left_uN, force_right_uN=self.force_right_uN,
        )

    def pillars_px(self, pixel_size_um: float) -> dict:
        """Pillar tops at rest as ``{"left": [[y, x]], "right": [[y, x]]}`` px (summary.json format)."""
        net = self.network
        return {
            "left": [(net.pillar_left_um / pixel_size_um).tolist()],
            "right": [(net.pillar_right_um / pixel_size_um).tolist()],
        }
