"""The plugin's one dock: the four steps as tabs (1. Setup, 2. Track, 3. Model, 4. Fit).

Opened from *Plugins ▸ EHT virtual particles ▸ EHT workflow*. One dock instead of four keeps
each step's forms, tables and plots at full height (four docks stacked in napari's right
column squeeze each other to their titles at 1366 × 768); the force/displacement plots and
the beat table open below the canvas.

The dock also connects the steps:

* the layer pickers of every step follow the layer the user just made or selected (see
  :mod:`._pickers`);
* the display magnification chosen in 2. Track applies to the model nodes of 3. and 4.;
* particles selected in the particle layer are plotted in 4. Fit too;
* 4. Fit's *Use in 3. Model* fills the Model step;
* the session file (1. Setup ▸ Save/Load session) holds the flow and beat settings of 2. Track and
  the parameters of 3. Model too: saved from those forms, shown in them when loaded;
* a results folder opened with *Open results folder…* (or File ▸ Open Folder) is shown by every
  step: recording, ROI, pillars, particles, tracks, force plot and beat table; the model parameters
  and fit/loop options of its ``session.json`` (when it has them) fill 3. Model and 4. Fit.

At start it warms napari's Shapes-layer compilation (numba) in a background thread, so that
the first ROI does not freeze the window (measured: the first Shapes layer took 5.8 s on the
GUI thread without the warm-up, 1.8 s with it, on this 2-core machine under load).
"""

from __future__ import annotations

import threading
from pathlib import Path

from qtpy.QtWidgets import QFileDialog, QTabWidget, QVBoxLayout, QWidget

from .. import _layers as L
from ._base import button, row
from .fit import FitWidget
from .model import ModelWidget
from .setup import SetupWidget
from .track import TrackWidget

_WARMED = threading.Event()
#: set when the warm-up has finished (benchmarks wait for it)
WARM_UP_DONE = threading.Event()


def warm_up_shapes():
    """Build one polygon Shapes layer model (no viewer, no Qt) so that napari's numba-compiled
    triangulation is compiled or loaded from its cache off the GUI thread."""
    if _WARMED.is_set():
        return
    _WARMED.set()
    try:
        import numpy as np
        from napari.layers import Shapes

        Shapes([np.array([[0.0, 0.0], [0.0, 10.0], [8.0, 12.0], [9.0, 1.0]])], shape_type="polygon")
        Shapes(None, ndim=2)
    except Exception:  # noqa: BLE001 - a warm-up only
        pass
    finally:
        WARM_UP_DONE.set()


class WorkflowDock(QWidget):
    """The four workflow steps in one tabbed dock."""

    def __init__(self, napari_viewer, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        threading.Thread(target=warm_up_shapes, name="eht-vp-warm-up", daemon=True).start()
        self.setup = SetupWidget(napari_viewer)
        self.track = TrackWidget(napari_viewer)
        self.model = ModelWidget(napari_viewer)
        self.fit = FitWidget(napari_viewer)
        self.tabs = QTabWidget()
        for w, name, tip in ((self.setup, "1. Setup", "Recording, pillars, tissue outline, virtual particles"),
                             (self.track, "2. Track", "Optical flow, tracks, pillar force, beats"),
                             (self.model, "3. Model", "Simulate the spring network"),
                             (self.fit, "4. Fit", "Fit the model, find what it misses, report")):
            i = self.tabs.addTab(w, name)
            self.tabs.setTabToolTip(i, tip)
        self.open_button = button("Open results folder…", "Show a results folder saved earlier: recording, ROI, "
                                                          "pillars, particles, tracks, force and beats.",
                                  lambda: self.open_results())
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addLayout(row(self.open_button))
        lay.addWidget(self.tabs, 1)
        self.setMinimumWidth(340)

        from ._messages import form_fields

        names = {**form_fields(self.setup.grid_form, "grid", "1. Setup ▸ Virtual particles"),
                 **form_fields(self.setup.pillar_form, "pillars", "1. Setup ▸ Pillars"),
                 **form_fields(self.track.flow_form, "flow", "2. Track"),
                 **form_fields(self.track.beat_form, "beats", "2. Track ▸ Beat detection settings"),
                 **form_fields(self.model.form, "model", "3. Model"),
                 **form_fields(self.fit.fit_form, "fit", "4. Fit"),
                 **form_fields(self.fit.diag_form, "diagnose", "4. Fit")}
        from ._effects_form import effect_label

        for effect, spins in self.model.effects.spins.items():  # ModelParams.effects: "model.effects.<e>.<p>"
            names[f"model.effects.{effect}"] = f"the effect “{effect_label(effect)}” in 3. Model"
            names.update({f"model.effects.{effect}.{p}": f"“{effect_label(p)}” of “{effect_label(effect)}” in 3. Model"
                          for p in spins})
        for step in (self.setup, self.track, self.model, self.fit):
            step.runner.fields.update(names)
        self.track.gain_changed.connect(self.model.draw_nodes)
        self.track.gain_changed.connect(self.fit.draw_layers)
        self.track.selection_changed.connect(self.fit.set_selection)
        self.fit.params_ready.connect(self._params_to_model)
        # the session file holds every step's parameters: saved from the forms, shown in them when loaded
        self.setup.step_params.update(flow=self.track.flow_params, beats=self.track.beat_form.value,
                                      model=self.model.params, fit=self.fit.fit_form.value,
                                      diagnose=self.fit.diag_form.value)
        self.setup.state_applied.connect(self._state_to_steps)
        self.track.runner.finished.connect(self._after_track)
        napari_viewer.layers.events.inserted.connect(self._on_inserted)
        self.destroyed.connect(lambda *_: _disconnect(napari_viewer.layers.events.inserted, self._on_inserted))
        for layer in list(napari_viewer.layers):  # a results folder opened before the dock
            self._adopt(layer)

    # -- connections ---------------------------------------------------------------------------------
    def _params_to_model(self, params):
        self.model.set_params(params, "the fit")
        self.tabs.setCurrentWidget(self.model)

    def _state_to_steps(self, state: dict):
        """A loaded session's flow, beat, model and fit/loop options fill 2. Track, 3. Model and 4. Fit."""
        from ...core.beats import BeatParams
        from ...core.fit.options import DiagnoseOptions, FitOptions
        from ...core.flow import FlowParams
        from ...core.model import ModelParams

        if state.get("flow") is not None:
            self.track.set_flow_params(FlowParams.from_dict(state["flow"]))
        if state.get("beats") is not None:
            self.track.beat_form.set_value(BeatParams.from_dict(state["beats"]))
        if state.get("model") is not None:
            self.model.set_params(ModelParams.from_dict(state["model"]), "the session")
        if state.get("fit") is not None:
            self.fit.fit_form.set_value(FitOptions.from_dict(state["fit"]))
        if state.get("diagnose") is not None:
            self.fit.diag_form.set_value(DiagnoseOptions.from_dict(state["diagnose"]))

    def _fit_options_of_run(self, run_dir):
        """A results folder's ``session.json`` fit/loop options (e.g. the E prior) fill 4. Fit, as
        loading that session would; a folder without them leaves the form as it is (3. Model
        shows the session's model parameters itself: :meth:`ModelWidget._on_tracks_changed`)."""
        from ._session_io import session_of_run

        s = session_of_run(run_dir)
        if s is not None:
            self._state_to_steps({"fit": s.fit, "diagnose": s.diagnose})

    def _after_track(self, state):
        if state == "done" and self.track.tracks is not None:
            g = self.track.gain()
            self.model.gain = self.fit.gain = g

    def _on_inserted(self, event=None):
        try:
            self._adopt(getattr(event, "value", None))
        except RuntimeError:  # dock deleted
            pass

    def _adopt(self, layer):
        """A tracks layer read from a results folder: show it in every step."""
        if layer is None or L.role_of(layer) != "tracks":
            return
        sub = L.eht_meta(layer.metadata)
        if not sub.get("run_dir") or sub.get("run") is not None or L.same_layer(layer, self.track.tracks_layer):
            return
        try:
            self.track.adopt_run_layer(layer)
        except Exception as exc:  # noqa: BLE001
            self.track.runner.report_error(exc)
            return
        g = self.track.gain()
        self.model.gain = self.fit.gain = g
        self.model.tracks_picker.set_layer(layer)
        self._fit_options_of_run(sub["run_dir"])
        self.fit.tracks_picker.set_layer(layer)
        self.tabs.setCurrentWidget(self.track)

    def open_results(self, path=None):
        """Open a results (run) folder: its layers, plots and beat table (asks when None)."""
        from .._runfolder import run_folder_layers

        if path is None:
            path = QFileDialog.getExistingDirectory(self, "Open a results folder")
            if not path:
                return None
        try:
            layers = run_folder_layers(Path(path))
        except Exception as exc:  # noqa: BLE001
            self.track.runner.report_error(exc)
            self.tabs.setCurrentWidget(self.track)
            return None
        added = []
        for data, kwargs, kind in layers:
            added.append(getattr(self.viewer, f"add_{kind}")(data, **kwargs))
        return added

    def stop_workers(self):
        for w in (self.setup, self.track, self.model, self.fit):
            w.stop_workers()

    def closeEvent(self, event):  # noqa: N802 - Qt API
        self.stop_workers()
        super().closeEvent(event)


def _disconnect(emitter, cb):
    try:
        emitter.disconnect(cb)
    except Exception:  # noqa: BLE001
        pass
