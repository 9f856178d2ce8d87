"""Step 3 — Model: simulate the Hill-type spring network on a tracked run.

The network is built from the measured tracks (:meth:`Network.from_run`: nodes = the virtual
particles at rest, pillars from the run, attached at the measured pillar rims like the fit) and
simulated with :func:`napari_eht_vp.core.model.simulate` on the recording's time base, in a
worker thread.

Parameters start from the measurement, not from fixed defaults: *Start from the measurement*
(run automatically when a run is picked) takes the beat rate, activation time, twitch shape,
stiffness, drag and tension amplitude the fit would start from
(:func:`core.fit.starts.informed_start`); *4. Fit* pushes its fitted parameters here. A results
folder whose ``session.json`` holds model parameters (a session saved with them) shows those
instead of an estimate.

The simulated nodes appear as a magenta Points layer that follows the current frame, with the
motion magnified like the tracks (so model and tracked positions are compared at the same
frame), and the simulated force and mean parallel displacement are plotted against the
measured ones.
"""

from __future__ import annotations

import numpy as np
from qtpy.QtWidgets import QCheckBox, QComboBox, QFileDialog, QVBoxLayout, QWidget

from .. import _layers as L
from ._base import WorkflowWidget, form_layout, put_layer, button, row, section_label
from ._effects_form import EffectsForm
from ._forms import ParamsForm
from ._mpl import qt_figure, style_axes_dark
from ._pickers import LayerPicker


def simulate_task(run, params, pillar_rim=True, tension=None, progress=None):
    """Network from the run's tracks and pillars, simulated on its time base (plain data out).

    tension : None (the parameters' Hill twitch) or ``{"kind": "himces" | path.csv, ...}``: the
    active-tension source of :func:`core.himces.tension_source` (hiMCES cell model, or a trace),
    scaled to the twitch's peak, rate and onset."""
    from ...core.errors import InputError
    from ...core.model import Network, simulate

    if tension and tension.get("kind") not in (None, "twitch"):
        from ...core.himces.source import tension_source

        if progress:
            progress(0, 1, "computing the hiMCES cell model's beat" if tension["kind"] == "himces"
                     else "reading the tension trace")
        extra = {k: v for k, v in tension.items() if k != "kind"}
        source = tension_source(tension["kind"], params.twitch, **extra)
        if hasattr(source, "cycle"):
            source.cycle()  # the limit cycle (seconds) here in the worker, not at the first plot
        params = params.replace(twitch=source)
    if not run.summary.get("pillars"):
        raise InputError("The model needs the pillar positions: place the pillars in 1. Setup and track again.")
    if progress:
        progress(0, 1, "building the network")
    tracks = run.tracks
    net = Network.from_run(run, pillar_rim=pillar_rim)
    if progress:
        progress(0, 1, f"simulating {net.n_nodes} nodes, {net.n_elements} elements")
    sim = simulate(net, params, tracks.time_s)
    return {"tracks": sim.to_tracks(tracks.pixel_size_um, tracks.fps), "force": sim.to_force(), "sim": sim}


def start_params_task(run, template, progress=None):
    """Model parameters from the measurement: the closed loop's informed start (beat rate,
    activation time, twitch shape, E, drag and tension amplitude), on the template's other settings."""
    import dataclasses

    from ...core.fit import FitOptions, build_problem
    from ...core.fit.starts import informed_start

    if progress:
        progress(0, 1, "estimating the model parameters from the measurement")
    problem = build_problem(run, FitOptions())
    values = informed_start(problem)
    fitted = problem.model.model_params(values)
    # what the start does not estimate stays as shown (the pillar stiffness from the run, the
    # thickness, the effects and the integrator settings)
    keep = {f.name: getattr(template, f.name) for f in dataclasses.fields(template)
            if f.name in ("integrator", "implicit_order", "dt_s", "max_dt_s", "rtol", "effects", "thickness_um",
                          "activation_scale_rows", "dashpot_eta_kPa_s", "gamma_pillar_uN_s_per_um",
                          "pillar_k_uN_per_um", "pillar_k_right_uN_per_um") and f.name not in values}
    return dataclasses.replace(fitted, **keep), values


class ModelWidget(WorkflowWidget):
    """Model parameters → Simulate → simulated nodes on the video, simulated vs measured force."""

    def __init__(self, napari_viewer, parent=None):
        super().__init__(napari_viewer, parent)
        import napari.layers as nl

        from ...core.model import ModelParams

        self.runner = self.add_runner()
        self.tracks_picker = LayerPicker(napari_viewer, nl.Tracks, role="tracks")
        self.tracks_picker.setToolTip("The tracked particles the model is built on and compared with.")
        self.tracks_picker.currentIndexChanged.connect(self._on_tracks_changed)
        self.form = ParamsForm(ModelParams(), hidden=("effects",), title_advanced="Advanced: drag, integrator")
        self.effects = EffectsForm()
        self.tension_kind = QComboBox()
        for text, kind in (("Hill twitch (the parameters above)", "twitch"),
                           ("hiMCES cell model (hiPSC-CM electrophysiology)", "himces"),
                           ("a tension trace (CSV file)…", "trace")):
            self.tension_kind.addItem(text, kind)
        self.tension_kind.setToolTip("Where the active tension comes from. hiMCES: a hiPSC-CM cell model "
                                     "(excitation, calcium, contraction) scaled to the twitch's peak, rate and onset; "
                                     "a CSV trace: columns time_s, tension_kPa (e.g. eht-vp himces's tension.csv).")
        self.tension_kind.currentIndexChanged.connect(self._on_tension_kind)
        self.himces_mode = QComboBox()
        self.himces_mode.addItems(["shortening", "isometric"])
        self.himces_mode.setToolTip("shortening: the cells shorten as in a tissue; isometric: at fixed length.")
        self.himces_condition = QComboBox()
        self.himces_condition.addItems(["normoxia", "hypoxia", "ischemia"])
        self.himces_condition.setToolTip("Oxygen supply of the cells.")
        self.himces_severity = QComboBox()
        self.himces_severity.addItem("1 (about 5 min)", 1)
        self.himces_severity.addItem("2 (about 10 min)", 2)
        self.himces_severity.setToolTip("Hypoxia / ischemia severity.")
        self.trace_path = None
        self.himces_box = QWidget()
        hf = form_layout(self.himces_box)
        hf.setContentsMargins(0, 0, 0, 0)
        hf.addRow("cells", self.himces_mode)
        hf.addRow("oxygen", self.himces_condition)
        hf.addRow("severity", self.himces_severity)
        self.himces_box.setVisible(False)
        self.rim = QCheckBox("attach the tissue at the pillar rims")
        self.rim.setChecked(True)
        self.rim.setToolTip("Connect the tissue to the measured rim of each pillar top (as the fit does); "
                            "unticked: to the pillar centres.")
        self.start_button = button("Start from the measurement", "Fill in the beat rate, activation time, twitch "
                                   "shape, stiffness, drag and tension from the tracked data (the fit's start).",
                                   self.start_from_measurement)
        self.simulate_button = button("Simulate", "Simulate the spring network with these parameters on the "
                                                  "recording's time axis.", self.simulate)
        self.runner.lock_while_running(self.simulate_button, self.start_button)
        self.fig, self.canvas, self.axes = qt_figure(2, height_in=3.4)
        style_axes_dark(self.fig, self.axes)
        self.canvas.setMinimumHeight(240)

        body = QWidget()
        lay = QVBoxLayout(body)
        f = form_layout()
        f.addRow("measured tracks", self.tracks_picker)
        lay.addLayout(f)
        lay.addWidget(section_label("Model parameters"))
        lay.addWidget(self.start_button)
        lay.addWidget(self.form)
        g = form_layout()
        g.addRow("active tension", self.tension_kind)
        lay.addLayout(g)
        lay.addWidget(self.himces_box)
        lay.addWidget(self.rim)
        lay.addWidget(section_label("Physical effects"))
        lay.addWidget(self.effects)
        lay.addLayout(row(self.simulate_button))
        lay.addWidget(section_label("Model vs measurement"))
        lay.addWidget(self.canvas)
        lay.addStretch(1)
        self.set_body(body)
        self.setMinimumWidth(320)
        self.result = None
        self.nodes_layer = None
        self.gain = None  # display magnification (set by the workflow from 2. Track)
        self._started_for = None
        self._run = None
        self.source = "defaults"  # where the parameters shown come from
        self._on_tracks_changed()

    # -- parameters ------------------------------------------------------------------------------
    def _on_tracks_changed(self, *_):
        """Prefill the pillar stiffness from the run. A results folder whose ``session.json`` has
        model parameters (saved with the session) shows them; otherwise the rest is estimated
        from the measurement the first time a run is picked."""
        layer = self.tracks_picker.layer()
        if layer is None:
            return
        try:
            run = L.run_from_layer(layer)
        except Exception:  # noqa: BLE001
            return
        from ._session_io import session_of_run

        session = session_of_run(run.path)
        saved = session.model_params() if session is not None and session.model is not None else None
        p = saved if saved is not None else self.form.value()
        k = run.summary.get("pillar_stiffness_uN_per_um")
        if k is None and run.force is not None and run.force.stiffness_left_uN_per_um:
            k = [run.force.stiffness_left_uN_per_um, run.force.stiffness_right_uN_per_um]
        if k is not None:
            kl, kr = (k, k) if np.isscalar(k) else k
            try:
                p = p.replace(pillar_k_uN_per_um=float(kl),
                              pillar_k_right_uN_per_um=None if np.isclose(kl, kr) else float(kr))
            except Exception:  # noqa: BLE001
                pass
        if saved is not None:  # the user's parameters of this run: not replaced by an estimate
            self._started_for = run
            self.set_params(p, "the results folder's session.json")
            return
        try:
            self.form.set_value(p)
        except Exception:  # noqa: BLE001
            pass
        if self._started_for is not run and run.summary.get("pillars") and not self.runner.running:
            self._started_for = run
            self.start_from_measurement()

    def _on_tension_kind(self, *_):
        kind = self.tension_kind.currentData()
        self.himces_box.setVisible(kind == "himces")
        if kind == "trace" and self.trace_path is None:
            path, _ = QFileDialog.getOpenFileName(self, "Tension trace (time_s, tension_kPa)", "", "CSV (*.csv)")
            if path:
                self.trace_path = path
            else:
                self.tension_kind.setCurrentIndex(0)

    def tension(self) -> dict | None:
        """The active-tension source chosen (None: the Hill twitch of the parameters)."""
        kind = self.tension_kind.currentData()
        if kind == "himces":
            return {"kind": "himces", "mode": self.himces_mode.currentText(),
                    "condition": self.himces_condition.currentText(), "severity": self.himces_severity.currentData()}
        if kind == "trace" and self.trace_path:
            return {"kind": str(self.trace_path)}
        return None

    def params(self):
        p = self.form.value()
        return p.replace(effects=self.effects.value())

    def set_params(self, params, source: str = ""):
        """Show ``params`` (e.g. the fitted ones pushed from 4. Fit)."""
        self.form.set_value(params)
        self.effects.set_value(params.effects)
        if source:
            self.source = source
            self.status.show_ok(f"Parameters from {source}. Press Simulate to compare with the measurement.")

    def start_from_measurement(self):
        picked = self.picked_run(self.tracks_picker, self.runner, self.params)
        if picked is None:
            return None
        run, template = picked

        def done(out):
            params, _values = out
            self.set_params(params, "the measurement (beat rate, timing and amplitude of the tracked data)")

        return self.runner.start(start_params_task, done, run, template, label="Estimating parameters")

    # -- simulation ------------------------------------------------------------------------------
    def simulate(self):
        picked = self.picked_run(self.tracks_picker, self.runner, self.params)
        if picked is None:
            return None
        run, params = picked
        self._run = run
        return self.runner.start(simulate_task, self.show_result, run, params, self.rim.isChecked(), self.tension(),
                                 label="Simulating")

    def show_result(self, result):
        self.result = result
        self.draw_nodes()
        self.plot(result)
        f = result["force"]
        sim_tracks = result["tracks"]
        kind = self.tension_kind.currentText() if self.tension() else "Hill twitch"
        msg = (f"Simulated {sim_tracks.n_tracks} nodes over {sim_tracks.n_frames} frames (parameters from "
               f"{self.source}; active tension: {kind}): peak force {np.max(f.force_uN):.3g} µN")
        mf = self._run.force
        if mf is not None and mf.has_force:
            msg += f", measured {np.max(mf.force_uN):.3g} µN"
        self.status.show_ok(msg + ". Magenta dots: model nodes; tracks: measured, at the same frame.")

    def draw_nodes(self, gain: float | None = None):
        if self.result is None:
            return
        if gain is not None:
            self.gain = gain
        st = self.result["tracks"]
        ref = int(self._run.tracks.reference_frame) if self._run is not None else 0
        data, kwargs, _ = L.frame_points_data(st.positions_px, st.track_id, "model nodes", L.MODEL_COLOR, "model",
                                              reference_frame=ref, gain=self.display_gain(),
                                              pixel_size_um=st.pixel_size_um, fps=st.fps)
        self.nodes_layer = put_layer(self.viewer, self.nodes_layer, data, kwargs, "points")

    def plot(self, result):
        ax_f, ax_d = self.axes
        for ax in self.axes:
            ax.clear()
        run = self._run
        mf = run.force
        sf = result["force"]
        if mf is not None and mf.has_force:
            ax_f.plot(mf.time_s, mf.force_uN, color="#e8e8e8", lw=1.4, label="measured")
        ax_f.plot(sf.time_s, sf.force_uN, color=L.MODEL_COLOR, lw=1.2, ls="--", label="model")
        ax_f.set_ylabel("force (µN)", fontsize=8)
        # mean |∥ displacement|: the two halves of the tissue move in opposite directions
        mt = run.tracks
        par_m = np.mean(np.abs(mt.split(mt.displacement_um)[0]), axis=1)
        st = result["tracks"]
        par_s = np.mean(np.abs(st.split(st.displacement_um)[0]), axis=1)
        ax_d.plot(mt.time_s, par_m, color="#00e5ff", lw=1.2, label="measured")
        ax_d.plot(st.time_s, par_s, color=L.MODEL_COLOR, lw=1.2, ls="--", label="model")
        ax_d.set_ylabel("mean |∥ disp.| (µm)", fontsize=8)
        ax_d.set_xlabel("time (s)")
        for ax in self.axes:
            ax.legend(fontsize=6.5, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False,
                      labelcolor="#d0d0d0", borderaxespad=0.1)
        style_axes_dark(self.fig, self.axes)
        self.canvas.draw_idle()
