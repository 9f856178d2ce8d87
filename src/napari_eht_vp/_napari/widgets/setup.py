"""Step 1 — Setup: recording metadata, pillars, tissue outline (ROI), virtual particles, session.

Every input of a tracking run lives in napari layers that the user can edit:

* the image layer (fps and µm/px in ``metadata["eht_vp"]``, scale in µm),
* an "ROI" Shapes layer (one polygon, px). *Draw ROI* draws into it: the outline drawn last
  replaces the earlier one (a suggested ROI is never used silently after the user drew one),
* a "pillars" Points layer with a ``side`` feature ("left"/"right"),
* a "virtual particles" Points layer with ``id``/``row``/``col`` features (move, delete and
  add points freely; added points get new ids).

"Suggest ROI" calls :func:`napari_eht_vp.core.roi.suggest_roi` and "Generate particles"
:func:`napari_eht_vp.core.particles.make_grid` in a worker thread. "Save/Load session"
uses :class:`napari_eht_vp.core.session.Session`, the same file ``eht-vp track --session``
reads; a session whose recording is not found keeps the error on screen and offers
*Locate recording…*.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from qtpy.QtCore import Signal
from qtpy.QtWidgets import QComboBox, QDoubleSpinBox, QFileDialog, QLabel, QSpinBox, QVBoxLayout, QWidget

from .. import _layers as L
from ._base import WorkflowWidget, form_layout, button, row, section_label
from ._forms import ParamsForm
from ._pickers import LayerPicker


def _suggest_roi_task(frames, pillars, progress=None):
    from ...core.roi import suggest_roi

    if progress:
        progress(0, 1, "finding the tissue")
    return np.asarray(suggest_roi(frames, pillars=pillars), float)


def _grid_task(roi, axis_or_pillars, params, pixel_size_um, shape_yx, progress=None):
    from ...core.particles import make_grid

    return make_grid(roi, axis_or_pillars, params, pixel_size_um=pixel_size_um, shape_yx=shape_yx)


def _find_pillars_task(frame, roi, max_radius_px, progress=None):
    """Both pillar tops of one frame, found without clicks (:func:`core.pillar_tops.detect_pillar_tops`)."""
    from ...core.pillar_tops import detect_pillar_tops

    if progress:
        progress(0, 1, "looking for the two pillar tops")
    left, right = detect_pillar_tops(np.asarray(frame, np.float64), roi=roi, max_radius_px=max_radius_px)
    return {"left": [left.center_yx.tolist()], "right": [right.center_yx.tolist()],
            "radius_px": {"left": float(left.edge_radius_px), "right": float(right.edge_radius_px)}}


def _spin(suffix: str, decimals: int, tooltip: str) -> QDoubleSpinBox:
    w = QDoubleSpinBox()
    w.setRange(0.0, 1e6)
    w.setDecimals(decimals)
    w.setSpecialValueText("unknown — enter it")
    w.setSuffix(f" {suffix}")
    w.setToolTip(tooltip)
    return w


class SetupWidget(WorkflowWidget):
    """Setup of a recording: metadata, pillars, ROI, particle grid, pillar stiffness, session."""

    #: emitted by :meth:`apply_state` with the state shown (the dock fills the other steps' forms)
    state_applied = Signal(object)

    def __init__(self, napari_viewer, parent=None):
        super().__init__(napari_viewer, parent)
        #: "flow" / "beats" / "model" -> a callable giving the other steps' current parameters for the
        #: session file (set by the dock; without it the values the recording's layer carries are saved)
        self.step_params: dict = {}
        import napari.layers as nl

        from ...core.particles import GridParams
        from ...core.pillars import PillarParams

        self.runner = self.add_runner()
        self.image_picker = LayerPicker(napari_viewer, nl.Image, role="image")
        self.image_picker.setToolTip("The recording to analyse (File ▸ Open, or File ▸ Open Sample).")
        self.image_picker.currentIndexChanged.connect(self._on_image_changed)
        self.file_label = QLabel("")
        self.file_label.setWordWrap(True)
        self.fps = _spin("frames/s", 3, "Frame rate of the recording. Filled in from the file when it stores one; "
                                        "type it in when the field says unknown.")
        self.pixel_size = _spin("µm/px", 4, "Size of one pixel in µm (from the microscope's calibration). Filled in "
                                            "from the file when it stores one.")
        self.fps.editingFinished.connect(self.apply_metadata)
        self.pixel_size.editingFinished.connect(self.apply_metadata)
        # the plane of a multi-channel / multi-plane (4-D, 5-D) stack: shown only for such a file
        self.planes_box = QWidget()
        self._planes_form = form_layout(self.planes_box)
        self._planes_form.setContentsMargins(0, 0, 0, 0)
        self.plane_spins: dict[str, QSpinBox] = {}
        for key, label, tip in (("channel", "channel", "The file holds several channels (C axis): the one to "
                                                       "analyse (0 = the first; eht-vp track --channel)."),
                                ("z", "z-plane", "The file holds several z-planes (Z axis): the one to analyse "
                                                 "(0 = the first; eht-vp track --z)."),
                                ("position", "position", "The file holds several XY positions (ND2) or scenes "
                                                         "(CZI): the one to analyse (0 = the first; eht-vp track "
                                                         "--position).")):
            spin = QSpinBox()
            spin.setToolTip(tip)
            spin.setKeyboardTracking(False)
            spin.valueChanged.connect(lambda *_: self.apply_planes())
            self.plane_spins[key] = spin
            self._planes_form.addRow(label, spin)
        self.planes_box.setVisible(False)

        # pillars
        self.pillar_picker = LayerPicker(napari_viewer, nl.Points, role="pillars", allow_none=True)
        self.pillar_picker.setToolTip("The Points layer with one point on each pillar top.")
        self.place_pillars_button = button(
            "Place pillars", "Click the top of the left pillar, then (with 'next point is' = right) the right "
            "one. Uses the pillar layer if there is one.", self.new_pillar_layer)
        self.find_pillars_button = button(
            "Find pillars", "Find both pillar tops in the first frame automatically (near the ends of the ROI when "
            "there is one). Check the points; move them if needed.", self.find_pillars)
        self.pillar_side = QComboBox()
        self.pillar_side.addItems(["left", "right"])
        self.pillar_side.setToolTip("Which pillar the next point you click belongs to.")
        self.pillar_side.currentTextChanged.connect(self._on_side_changed)
        self.pillar_form = ParamsForm(PillarParams(), hidden=("left", "right"),
                                      title_advanced="Pillar geometry and tracking")
        self.pillar_form.widget("stiffness_uN_per_um").changed.connect(lambda *_: self.apply_metadata())

        # ROI
        self.roi_picker = LayerPicker(napari_viewer, nl.Shapes, role="roi", allow_none=True)
        self.roi_picker.setToolTip("The Shapes layer with the tissue outline (its largest polygon is used).")
        self.suggest_button = button("Suggest ROI", "Find the tissue automatically (between the pillars if they "
                                                    "are placed).", self.suggest_roi)
        self.draw_button = button("Draw ROI", "Draw the tissue outline: click its corners, double-click to close. "
                                              "The new outline replaces the old one.", self.draw_roi)

        # grid
        self.grid_form = ParamsForm(GridParams())
        for name in ("rows", "cols"):  # None only when a spacing is given: no box of their own
            self.grid_form.field(name).none_box.visible = False
        self.particles_picker = LayerPicker(napari_viewer, nl.Points, role="particles", allow_none=True)
        self.particles_picker.setToolTip("The Points layer with the virtual particles (move, add or delete them).")
        self.grid_button = button("Generate particles", "Lay the grid of virtual particles in the ROI (replaces the "
                                                        "particles of the particle layer).", self.generate_grid)

        # session
        self.save_button = button("Save session…", "Write every input (recording, ROI, pillars, particles, "
                                                    "settings) to one file; eht-vp track --session reads it.",
                                  lambda: self.save_session())
        self.load_button = button("Load session…", "Restore the inputs saved in a session file.",
                                  lambda: self.load_session())
        self.locate_button = button("Locate recording…", "The session's recording was not found where it was: "
                                                         "pick the file.", lambda: self.locate_recording())
        self.locate_button.setVisible(False)
        self._pending_state = None
        self.runner.lock_while_running(self.suggest_button, self.grid_button, self.find_pillars_button)
        self._watched_roi = None

        # layout
        body = QWidget()
        lay = QVBoxLayout(body)
        lay.addWidget(section_label("Recording"))
        form = form_layout()
        form.addRow("recording", self.image_picker)
        form.addRow("", self.file_label)
        form.addRow("frame rate", self.fps)
        form.addRow("pixel size", self.pixel_size)
        lay.addLayout(form)
        lay.addWidget(self.planes_box)

        lay.addWidget(section_label("Pillars"))
        pf = form_layout()
        pf.addRow("pillar points", self.pillar_picker)
        pf.addRow("", row(self.place_pillars_button, self.find_pillars_button))
        pf.addRow("next point is", self.pillar_side)
        lay.addLayout(pf)
        lay.addWidget(self.pillar_form)

        lay.addWidget(section_label("Tissue outline (ROI)"))
        rf = form_layout()
        rf.addRow("ROI layer", self.roi_picker)
        lay.addLayout(rf)
        lay.addLayout(row(self.suggest_button, self.draw_button))

        lay.addWidget(section_label("Virtual particles"))
        lay.addWidget(self.grid_form)
        gf = form_layout()
        gf.addRow("particle layer", self.particles_picker)
        lay.addLayout(gf)
        lay.addWidget(self.grid_button)

        lay.addWidget(section_label("Session"))
        lay.addLayout(row(self.save_button, self.load_button))
        lay.addWidget(self.locate_button)
        lay.addStretch(1)
        self.set_body(body)
        self.setMinimumWidth(320)
        self._on_image_changed()

    # -- recording metadata ---------------------------------------------------------------------
    def image_layer(self):
        return self.image_picker.layer()

    def _on_image_changed(self, *_):
        layer = self.image_layer()
        self._show_planes(layer)
        if layer is None:
            self.file_label.setText("Open a recording (File ▸ Open) or the sample (File ▸ Open Sample).")
            return
        sub = L.eht_meta(layer.metadata)
        self.file_label.setText(f"<small>{sub.get('path') or 'not saved to a file (e.g. the sample)'}</small>")
        fps, px = L.physical_from_layer(layer.metadata, layer.scale)
        self.fps.setValue(fps or 0.0)
        self.pixel_size.setValue(px or 0.0)
        if sub.get("pillar_params"):
            from ...core.pillars import PillarParams

            try:
                self.pillar_form.set_value(PillarParams.from_dict(sub["pillar_params"]))
            except Exception:  # noqa: BLE001 - stale metadata: keep the form
                pass
        elif sub.get("pillar_stiffness_uN_per_um") is not None:
            self.set_stiffness(sub["pillar_stiffness_uN_per_um"])
        if sub.get("grid_params"):
            from ...core.particles import GridParams

            try:
                self.grid_form.set_value(GridParams.from_dict(sub["grid_params"]))
            except Exception:  # noqa: BLE001
                pass

    def _show_planes(self, layer):
        """The channel / z-plane fields: shown for a 4-D/5-D stack, set to the plane on screen."""
        planes = (L.eht_meta(layer.metadata).get("planes") or {}) if layer is not None else {}
        for key, spin in self.plane_spins.items():
            spin.blockSignals(True)
            if key in planes:
                spin.setRange(0, int(planes[key][1]) - 1)
                spin.setValue(int(planes[key][0]))
                spin.setSuffix(f"  of 0–{int(planes[key][1]) - 1}")
            spin.blockSignals(False)
            spin.setVisible(key in planes)
            self._planes_form.labelForField(spin).setVisible(key in planes)
        self.planes_box.setVisible(bool(planes))

    def apply_planes(self, **chosen):
        """Show (and analyse) another channel / z-plane of the 4-D/5-D stack: the image layer's
        frames are read again at the plane chosen in the fields (or given: ``channel=``, ``z=``,
        ``position=``);
        the ROI, pillars and particles stay."""
        layer = self.image_layer()
        if layer is None:
            return
        sub = L.eht_meta(layer.metadata)
        planes = sub.get("planes") or {}
        want = {k: int(chosen.get(k, self.plane_spins[k].value())) for k in planes}
        if not planes or not sub.get("path") or want == L.chosen_planes(layer.metadata):
            return
        from ...core.video import read_video

        try:
            video = read_video(sub["path"], **want)
        except Exception as exc:  # noqa: BLE001 - e.g. the file changed on disk
            self.runner.report_error(exc)
            self._show_planes(layer)
            return
        layer.data = video.data
        layer.metadata = L.with_meta(layer.metadata, planes={k: [want[k], int(planes[k][1])] for k in planes})
        self._show_planes(layer)
        words = ", ".join(f"{'z-plane' if k == 'z' else k} {v}" for k, v in want.items())
        self.status.show_ok(f"Showing {words} of {Path(sub['path']).name}.")

    def physical(self) -> tuple[float | None, float | None]:
        """(fps, µm/px) as entered (None when unknown)."""
        return (self.fps.value() or None), (self.pixel_size.value() or None)

    def pillar_params(self):
        """:class:`PillarParams` as entered (points from the pillar layer when complete)."""
        params = self.pillar_form.value()
        try:
            pil = self.pillars()
        except Exception:  # noqa: BLE001 - incomplete pillar layer
            pil = None
        if pil:
            params = params.replace(left=pil["left"], right=pil["right"])
        return params

    def pillar_stiffness(self) -> tuple[float, float] | None:
        """(k_left, k_right) µN/µm from the stiffness or the geometry, None if unknown."""
        try:
            return self.pillar_form.value().stiffness()
        except Exception:  # noqa: BLE001 - incomplete geometry
            return None

    def set_stiffness(self, k):
        k = np.atleast_1d(np.asarray(k, float))
        self.pillar_form.field("stiffness_uN_per_um").set(float(k[0]) if k[0] > 0 else None)
        if k.size > 1 and not np.isclose(k[1], k[0]):
            self.pillar_form.field("stiffness_right_uN_per_um").set(float(k[1]))

    def apply_metadata(self):
        """Write fps, µm/px and the pillar settings into the image layer and scale the plugin layers."""
        layer = self.image_layer()
        if layer is None:
            return
        fps, px = self.physical()
        try:
            pp = self.pillar_form.value().to_dict()
        except Exception as exc:  # noqa: BLE001 - a bad value: say so, keep the old metadata
            self.runner.report_error(exc)
            return
        pp.pop("left", None)
        pp.pop("right", None)
        k = self.pillar_stiffness()
        layer.metadata = L.with_meta(layer.metadata, fps=fps, pixel_size_um=px, pillar_params=pp,
                                     pillar_stiffness_uN_per_um=list(k) if k else None)
        if px:
            layer.scale = L.spatial_scale(px, layer.ndim)
            for other in self.viewer.layers:
                if not L.same_layer(other, layer) and L.role_of(other) in L.ROLES:
                    other.scale = L.spatial_scale(px, other.ndim)
                    other.metadata = L.with_meta(other.metadata, pixel_size_um=px)

    # -- pillars -----------------------------------------------------------------------------------
    def pillar_layer(self):
        return self.pillar_picker.layer()

    def new_pillar_layer(self):
        """Put the pillar layer (a new one when there is none) in 'add points' mode."""
        layer = self.pillar_layer()
        if layer is None:
            _, px = self.physical()
            data, kwargs, _ = L.pillar_layer_data({}, px)
            layer = self.viewer.add_points(data, **kwargs)
        layer.feature_defaults["side"] = self.pillar_side.currentText()
        self.viewer.layers.selection.active = layer
        layer.mode = "add"
        self.pillar_picker.set_layer(layer)
        self.status.show_info("Click the top of each pillar (set 'next point is' before each). "
                              "Select a point and press Delete to remove it.")
        return layer

    def find_pillars(self):
        """Detect both pillar tops in the first frame (worker); the result replaces the pillar points."""
        layer = self.image_layer()
        if layer is None:
            self.status.show_error("Open a recording first (File ▸ Open).")
            return None
        try:
            roi = self.roi()
        except Exception:  # noqa: BLE001 - no usable ROI: search the whole frame
            roi = None
        video = L.video_from_layer(layer.data, layer.metadata, layer.scale)
        max_r = self.pillar_form.value().max_radius_px
        return self.runner.start(_find_pillars_task, self._show_found_pillars, video.frame(0), roi, max_r,
                                 label="Finding pillars")

    def _show_found_pillars(self, found):
        self.set_pillars({"left": found["left"], "right": found["right"]})
        r = found["radius_px"]
        self.status.show_ok(f"Pillar tops found (radius {r['left']:.0f} and {r['right']:.0f} px). Check that the "
                            "orange cross is on the left top and the blue one on the right top; drag them if not.")

    def _on_side_changed(self, side):
        layer = self.pillar_layer()
        if layer is not None:
            layer.feature_defaults["side"] = side

    def pillars(self) -> dict | None:
        layer = self.pillar_layer()
        if layer is None or len(layer.data) == 0:
            return None
        return L.pillars_from_points(layer.data, layer.features)

    def set_pillars(self, pillars: dict):
        _, px = self.physical()
        data, kwargs, _ = L.pillar_layer_data(pillars, px)
        layer = self.pillar_layer()
        if layer is None:
            layer = self.viewer.add_points(data, **kwargs)
        else:
            layer.data = data
            layer.features = kwargs["features"]
        self.pillar_picker.set_layer(layer)
        return layer

    # -- ROI ---------------------------------------------------------------------------------------
    def roi_layer(self):
        return self.roi_picker.layer()

    def roi(self) -> np.ndarray | None:
        layer = self.roi_layer()
        if layer is None or len(layer.data) == 0:
            return None
        return L.roi_from_shapes(layer.data)

    def set_roi(self, polygon_yx):
        _, px = self.physical()
        data, kwargs, _ = L.roi_layer_data(polygon_yx, px)
        layer = self.roi_layer()
        if layer is None:
            layer = self.viewer.add_shapes(data, **kwargs)
        else:
            layer.data = data
            layer.shape_type = ["polygon"]
        self.roi_picker.set_layer(layer)
        self._watch_roi(layer)
        return layer

    def draw_roi(self):
        """Draw the outline into the ROI layer (a new one when there is none); the polygon
        drawn last replaces the earlier ones."""
        layer = self.roi_layer()
        if layer is None:
            _, px = self.physical()
            _, kwargs, _ = L.roi_layer_data(np.zeros((0, 2)), px)
            kwargs.pop("shape_type")
            layer = self.viewer.add_shapes(None, ndim=2, **kwargs)
        self.roi_picker.set_layer(layer)
        self._watch_roi(layer)
        self.viewer.layers.selection.active = layer
        layer.mode = "add_polygon"
        self.status.show_info("Click around the tissue and double-click to close the outline; "
                              "it replaces the previous one.")
        return layer

    def _watch_roi(self, layer):
        if L.same_layer(self._watched_roi, layer):
            return
        if self._watched_roi is not None:
            try:
                self._watched_roi.events.data.disconnect(self._on_roi_data)
            except Exception:  # noqa: BLE001
                pass
        layer.events.data.connect(self._on_roi_data)
        self._watched_roi = layer

    def _on_roi_data(self, event=None):
        """A polygon was added to the ROI layer: keep only the newest one."""
        action = str(getattr(event, "action", "")).split(".")[-1].lower()
        layer = self._watched_roi
        if action != "added" or layer is None or len(layer.data) < 2:
            return
        keep = layer.data[-1]
        layer.events.data.disconnect(self._on_roi_data)
        try:
            layer.data = [keep]
            layer.shape_type = ["polygon"]
        finally:
            layer.events.data.connect(self._on_roi_data)
        self.status.show_ok("The drawn outline replaces the previous ROI. Generate the particles again to use it.")

    def suggest_roi(self):
        """Run :func:`core.roi.suggest_roi` on the recording in a worker; the result replaces the ROI."""
        layer = self.image_layer()
        if layer is None:
            self.status.show_error("Open a recording first (File ▸ Open).")
            return None
        try:
            pillars = self.pillars()
        except Exception:  # noqa: BLE001 - incomplete pillar layer: suggest without it
            pillars = None
        video = L.video_from_layer(layer.data, layer.metadata, layer.scale)
        return self.runner.start(_suggest_roi_task, self._show_suggested_roi, video.data, pillars,
                                 label="Suggest ROI")

    def _show_suggested_roi(self, polygon):
        self.set_roi(polygon)
        self.status.show_ok("ROI suggested: check it, edit its corners or Draw ROI to replace it. "
                            "Then Generate particles.")

    # -- particle grid -----------------------------------------------------------------------------
    def particles_layer(self):
        return self.particles_picker.layer()

    def grid_params(self):
        return self.grid_form.value()

    def generate_grid(self):
        """Make the VP grid in the ROI (worker); the result replaces the particle layer."""
        layer = self.image_layer()
        try:
            roi = self.roi()
        except Exception as exc:  # noqa: BLE001
            self.runner.report_error(exc)
            return None
        if roi is None:
            self.status.show_error("Set an ROI first (Suggest ROI or Draw ROI).")
            return None
        try:
            pillars = self.pillars()
            params = self.grid_params()
        except Exception as exc:  # noqa: BLE001
            self.runner.report_error(exc)
            return None
        self._grid_note = ""
        if pillars is not None:
            axis = (np.mean(pillars["left"], axis=0), np.mean(pillars["right"], axis=0))
        else:
            axis = np.array([0.0, 1.0])
            self._grid_note = " No pillar points: the grid follows the image's x axis."
        shape_yx = tuple(layer.data.shape[-2:]) if layer is not None else None
        _, px = self.physical()
        if layer is not None:
            layer.metadata = L.with_meta(layer.metadata, grid_params=params.to_dict())
        return self.runner.start(_grid_task, self.set_particles, roi, axis, params, px, shape_yx,
                                 label="Generate particles")

    def set_particles(self, grid):
        """Show a :class:`ParticleGrid` (or (positions, id, row, col)) in the particle layer."""
        if isinstance(grid, tuple):
            pos, ids, row_, col = grid
        else:
            pos, ids, row_, col = grid.positions_px, grid.track_id, grid.row, grid.col
        _, px = self.physical()
        data, kwargs, _ = L.particles_layer_data(pos, ids, row_, col, px)
        layer = self.particles_layer()
        if layer is None:
            layer = self.viewer.add_points(data, **kwargs)
        else:
            layer.data = data
            layer.features = kwargs["features"]
        layer.metadata = L.with_meta(layer.metadata, role="particles",
                                     axis_yx=np.asarray(getattr(grid, "axis_yx", (0, 1))).tolist())
        self.particles_picker.set_layer(layer)
        self.status.show_ok(f"{len(pos)} virtual particles. Move, delete (select + Delete) or add points as "
                            f"needed, then go to 2. Track.{getattr(self, '_grid_note', '')}")
        return layer

    def particles(self):
        """(positions px, track ids, rows, cols) of the particle layer (None without one)."""
        layer = self.particles_layer()
        if layer is None:
            return None
        return L.particles_from_points(layer.data, layer.features)

    def particle_grid(self):
        """The particle layer as a core ``ParticleGrid`` (None without one)."""
        from ...core.particles import ParticleGrid

        parts, layer = self.particles(), self.particles_layer()
        if parts is None:
            return None
        return ParticleGrid.from_points(*parts, axis_yx=L.eht_meta(layer.metadata).get("axis_yx") or (0.0, 1.0))

    # -- session ---------------------------------------------------------------------------------------
    def session(self):
        """The current inputs as a core ``Session``."""
        from ._session_io import state_to_session

        return state_to_session(self.state())

    def state(self) -> dict:
        """Everything the widget knows, as plain data."""
        layer = self.image_layer()
        fps, px = self.physical()
        try:
            pillars = self.pillars()
        except Exception:  # noqa: BLE001
            pillars = None
        parts = self.particle_grid()
        sub = L.eht_meta(layer.metadata) if layer is not None else {}
        return {
            "flow": sub.get("flow_params"), "beats": sub.get("beat_params"), "model": sub.get("model_params"),
            "fit": sub.get("fit_options"), "diagnose": sub.get("diagnose_options"),
            "video_path": sub.get("path"), **(L.chosen_planes(layer.metadata) if layer is not None else {}),
            "fps": fps, "pixel_size_um": px, "roi": self.roi(), "grid": self.grid_params(),
            "particles": parts, "pillars": pillars, "pillar_params": self.pillar_params(),
            **self._step_params(),
        }

    def _step_params(self) -> dict:
        out = {}
        for key, current in self.step_params.items():
            try:
                out[key] = current()
            except Exception:  # noqa: BLE001 - an invalid form: keep what the layer carries
                pass
        return out

    def save_session(self, path=None):
        from ._session_io import save_session_file

        if path is None:
            path, _ = QFileDialog.getSaveFileName(self, "Save session", "session.json", "Session (*.json)")
            if not path:
                return None
        try:
            out = save_session_file(path, self.state())
        except Exception as exc:  # noqa: BLE001
            self.runner.report_error(exc)
            return None
        self.status.show_ok(f"Session saved: {out}")
        return out

    def load_session(self, path=None):
        """Restore a session file; when its recording is not found the error stays on screen
        and *Locate recording…* finishes the loading."""
        from ._session_io import load_session_file

        if path is None:
            path, _ = QFileDialog.getOpenFileName(self, "Load session", "", "Session (*.json)")
            if not path:
                return None
        try:
            state = load_session_file(path)
        except Exception as exc:  # noqa: BLE001
            self.runner.report_error(exc)
            return None
        if not self._ensure_video(state.get("video_path"), state.get("fps"), state.get("pixel_size_um"), state):
            self._pending_state = state
            self.locate_button.setVisible(True)
            from ...core.errors import InputError

            self.runner.report_error(InputError(
                f"The session's recording was not found: press 'Locate recording…' and pick it "
                f"(it was {state.get('video_path')})."))
            return None
        self.apply_state(state)
        self.status.show_ok(f"Session loaded: {Path(path).name}.")
        return state

    def locate_recording(self, path=None):
        """Open the recording of the session being loaded from ``path`` (asks when None) and
        finish loading the session."""
        state = self._pending_state
        if path is None:
            path, _ = QFileDialog.getOpenFileName(self, "Locate the recording", "",
                                                  "Recordings (*.tif *.tiff *.ome.tif *.avi *.mp4 *.mov *.nd2 *.czi);;"
                                                  "All files (*)")
            if not path:
                return None
        if state is None:
            return None
        state = dict(state, video_path=str(path))
        if not self._ensure_video(state["video_path"], state.get("fps"), state.get("pixel_size_um"), state):
            from ...core.errors import InputError

            self.runner.report_error(InputError(f"This file cannot be opened as a recording: {path}"))
            return None
        self._pending_state = None
        self.locate_button.setVisible(False)
        self.apply_state(state)
        self.status.show_ok(f"Session loaded with the recording {Path(path).name}.")
        return state

    def apply_state(self, state: dict):
        """Show a state dict (as from :meth:`state`) in the layers and editors (the recording
        must be open: see :meth:`load_session`)."""
        self._ensure_video(state.get("video_path"), state.get("fps"), state.get("pixel_size_um"), state)
        if state.get("fps"):
            self.fps.setValue(float(state["fps"]))
        if state.get("pixel_size_um"):
            self.pixel_size.setValue(float(state["pixel_size_um"]))
        if state.get("pillar_params") is not None:
            self.pillar_form.set_value(state["pillar_params"])
        elif state.get("pillar_stiffness_uN_per_um"):
            self.set_stiffness(state["pillar_stiffness_uN_per_um"])
        self.apply_metadata()
        layer = self.image_layer()
        if layer is not None:
            extra = {}
            for key, name in (("flow", "flow_params"), ("beats", "beat_params"), ("model", "model_params"),
                              ("fit", "fit_options"), ("diagnose", "diagnose_options")):
                v = state.get(key)
                if v is not None:
                    extra[name] = v.to_dict() if hasattr(v, "to_dict") else v
            layer.metadata = L.with_meta(layer.metadata, **extra)
        if state.get("grid") is not None:
            self.grid_form.set_value(state["grid"])
        if state.get("pillars"):
            self.set_pillars(state["pillars"])
        if state.get("roi") is not None:
            self.set_roi(state["roi"])
        if state.get("particles") is not None:
            self.set_particles(state["particles"])
        self.state_applied.emit(state)

    def _ensure_video(self, path, fps=None, pixel_size_um=None, state=None) -> bool:
        """Pick (or open) the recording at ``path`` (at the ``channel`` / ``z`` / ``position`` of
        ``state`` for a 4-D/5-D stack); False when it cannot be found or read."""
        state = state or {}
        if not path:
            return self.image_layer() is not None
        for lyr in self.viewer.layers:
            lp = L.eht_meta(lyr.metadata).get("path")
            if lp and Path(lp).resolve() == Path(path).resolve():
                self.image_picker.set_layer(lyr)
                self.apply_planes(**{k: state[k] for k in ("channel", "z", "position") if state.get(k) is not None})
                return True
        if not Path(path).exists():
            return False
        got = L.read_recording(path, channel=state.get("channel"), z=state.get("z"), position=state.get("position"))
        if got is None:
            return False
        video = got[0].with_metadata(fps=fps, pixel_size_um=pixel_size_um)
        data, kwargs, _ = L.video_layer_data(video, planes=got[1])
        layer = self.viewer.add_image(data, **kwargs)
        self.image_picker.set_layer(layer)
        return True
