"""Step 2 — Track: optical flow, virtual-particle tracks, pillar deflection and force.

"Run tracking" calls :func:`napari_eht_vp.core.pipeline.run_track` — the function behind
``eht-vp track`` — in a worker thread with one progress bar and Cancel. It writes the run
folder (``tracks.csv``, ``force.csv``, ``pillars.csv``, ``beats.csv``, ``summary.json``,
``session.json``) into the *results folder*: by default ``<recording>.eht-vp`` next to the
recording (shown, and changeable, before the run), never a temporary folder.

Results (made on the main thread): a "VP tracks" layer coloured by the displacement, the
pillar tracks and the tracked pillar discs, with the motion drawn magnified (*show motion ×*,
named in the layer names; the saved numbers are the true ones), doubtful particles marked
with a red ✕, and the plot dock (force, ∥/⊥ displacement of the selected particles, beat
markers, metrics table).

Editing: after a run, moving, adding or deleting points in the particle layer re-tracks only
those particles from the flow kept in a :class:`~napari_eht_vp.core.tracking.FlowCache`
(:func:`core.tracking.retrack`, no flow recomputed) and updates the layers and ``tracks.csv``.
A new run gets a new cache; the previous one is kept until the new run is complete, so a
cancelled re-run leaves the earlier tracks editable.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from qtpy.QtCore import Signal
from qtpy.QtWidgets import QCheckBox, QComboBox, QFileDialog, QLineEdit, QVBoxLayout, QWidget

from .. import _layers as L
from .._runfolder import beat_markers_from_summary, default_run_folder, pillar_tracks_layer_data
from ._base import WorkflowWidget, form_layout, put_layer, button, row, section_label
from ._edits import apply_particle_edits
from ._forms import ParamsForm
from ._pickers import LayerPicker

#: particles whose tracking quality is below this are drawn as doubtful (red ✕)
from ...core.tracking import DOUBTFUL_QUALITY  # noqa: E402


# -- worker functions (plain data in, plain data out; never touch the viewer) -----------------
def track_task(video, session, out_dir, particles, cache, progress=None):
    """Run :func:`core.pipeline.run_track` (the CLI's pipeline) and return its TrackResult."""
    from ...core.pipeline import run_track

    return run_track(video, session, out_dir=out_dir, particles=particles, progress=progress, cache=cache)


def retrack_task(tracks, cache, ids, positions, row_, col, run_dir, progress=None):
    """Re-track edited particles from the cached flow; rewrite ``tracks.csv`` of the run."""
    new, edits = apply_particle_edits(tracks, cache, ids, positions, row_, col, progress=progress)
    if run_dir is not None and not edits.empty:
        from ...core.rundir import replace_tracks

        replace_tracks(run_dir, new)  # the run folder stays whole (manifest, summary, session)
    return new, edits


def export_task(run_dir, out_dir, progress=None):
    """Copy the (up-to-date) run folder to ``out_dir``."""
    out = Path(out_dir)
    shutil.copytree(run_dir, out, dirs_exist_ok=True)
    return out


def movie_task(run, out_path, video, params, progress=None):
    """Write the overlay movie (:func:`core.movie.write_overlay_movie`, like ``eht-vp movie``)."""
    from ...core.movie import write_overlay_movie

    return write_overlay_movie(run, out_path, video=video, params=params, progress=progress)


def beat_markers(beats: dict) -> tuple[dict, dict | None]:
    """(markers {"onset": [s], "peak": [s]}, metrics table) from the pipeline's beat results
    (force beats when present, else deflection, else displacement)."""
    for key in ("force", "deflection", "displacement"):
        b = beats.get(key)
        if b is not None and b.n_beats:
            tab = b.table()
            markers = {"onset": [v for v in tab["onset_s"] if v is not None and np.isfinite(v)],
                       "peak": [v for v in tab["peak_s"] if v is not None and np.isfinite(v)]}
            return markers, tab
    return {}, None


#: flows of a run smaller than this are kept in RAM, larger ones in a temporary file (the file's page
#: writes made tracking the sample 1.1–1.3× slower in wall time, at the same CPU time)
CACHE_IN_MEMORY_BYTES = 512 * 2**20


def _cache_bytes(video, session, particles) -> float:
    """Estimated size of a run's flow cache: frames × (ROI bbox + margin) × 8 bytes."""
    pts = [np.asarray(session.roi, float).reshape(-1, 2)] if session.roi is not None else []
    if particles is not None:
        pts.append(np.asarray(particles.positions_px, float).reshape(-1, 2))
    if not pts:
        return float("inf")
    p = np.vstack(pts)
    m = 2 * float(session.flow.roi_margin_px)
    h, w = np.ptp(p[:, 0]) + m, np.ptp(p[:, 1]) + m
    return float(video.n_frames) * h * w * 8.0


GAIN_CHOICES = (("automatic", None), ("×1 (true size)", 1), ("×5", 5), ("×10", 10), ("×20", 20))


class TrackWidget(WorkflowWidget):
    """Run the tracking pipeline on the layers prepared in Setup and show the results."""

    #: the display magnification changed (the Model step redraws its nodes with it)
    gain_changed = Signal(float)
    #: track ids of the particles selected in the particle layer
    selection_changed = Signal(object)

    def __init__(self, napari_viewer, parent=None):
        super().__init__(napari_viewer, parent)
        import napari.layers as nl

        from ...core.beats import BeatParams
        from ...core.flow import FlowParams

        self.runner = self.add_runner()
        self.image_picker = LayerPicker(napari_viewer, nl.Image, role="image")
        self.roi_picker = LayerPicker(napari_viewer, nl.Shapes, role="roi", allow_none=True)
        self.particles_picker = LayerPicker(napari_viewer, nl.Points, role="particles", allow_none=True)
        self.pillar_picker = LayerPicker(napari_viewer, nl.Points, role="pillars", allow_none=True)
        self.image_picker.currentIndexChanged.connect(self._on_image_changed)

        self.flow_form = ParamsForm(FlowParams(), title_advanced="Advanced flow settings")
        self.flow_form.widget("method").changed.connect(lambda *_: self._show_backend())
        self.beat_form = ParamsForm(BeatParams(), title_advanced="Beat detection settings")
        self.out_dir = QLineEdit()
        self.out_dir.setToolTip("The results of every run are saved here (tracks.csv, force.csv, beats.csv, "
                                "summary.json, session.json). Default: a folder next to the recording.")
        self.out_dir.textEdited.connect(lambda *_: setattr(self, "_out_dir_edited", True))
        self._out_dir_edited = False
        self.browse_button = button("Choose…", "Pick the results folder.", self._browse_out)
        self.open_button = button("Show", "Open the results folder in the file manager.", self.open_results_folder)
        self.retrack_edits = QCheckBox("re-track moved or added particles at once")
        self.retrack_edits.setChecked(True)
        self.retrack_edits.setToolTip("After a run, moving, adding or deleting a particle re-tracks only that "
                                      "particle from the kept flow (no flow recomputed).")
        self.gain_box = QComboBox()
        for text, g in GAIN_CHOICES:
            self.gain_box.addItem(text, g)
        self.gain_box.setToolTip("Motion in EHTs is 1–2 px: draw the tracks, pillar discs and model nodes with "
                                 "the displacement magnified. Only the drawing changes; the numbers are true.")
        self.gain_box.currentIndexChanged.connect(lambda *_: self._redraw_gain())

        self.run_button = button("Run tracking", "Track the particles and pillars through the whole recording "
                                                 "(optical flow); saves the results folder.", self.run_tracking)
        self.export_button = button("Save a copy…", "Copy the results folder (with your particle edits) to "
                                                    "another folder.", lambda: self.export())
        self.export_button.setEnabled(False)
        self.movie_button = button("Save overlay movie…", "Write a movie of the recording with the particles, their "
                                                          "displacement (magnified as shown) and the pillar discs "
                                                          "(MP4 or AVI).", lambda: self.save_movie())
        self.movie_button.setEnabled(False)
        self.runner.lock_while_running(self.run_button, self.export_button, self.movie_button)

        body = QWidget()
        lay = QVBoxLayout(body)
        lay.addWidget(section_label("Inputs (from 1. Setup)"))
        f = form_layout()
        f.addRow("recording", self.image_picker)
        f.addRow("ROI", self.roi_picker)
        f.addRow("particles", self.particles_picker)
        f.addRow("pillars", self.pillar_picker)
        lay.addLayout(f)
        lay.addWidget(section_label("Optical flow"))
        lay.addWidget(self.flow_form)
        lay.addWidget(self.beat_form)
        lay.addWidget(section_label("Results folder"))
        lay.addWidget(self.out_dir)
        lay.addLayout(row(self.browse_button, self.open_button))
        lay.addWidget(self.run_button)
        lay.addWidget(section_label("Display and edits"))
        g = form_layout()
        g.addRow("show motion", self.gain_box)
        lay.addLayout(g)
        lay.addWidget(self.retrack_edits)
        lay.addLayout(row(self.export_button, self.movie_button))
        lay.addStretch(1)
        self.set_body(body)
        self.setMinimumWidth(320)

        self.run_data = None  # RunData shown (in memory, with the user's edits)
        self.tracks = None  # current Tracks (after edits)
        self.result = None  # TrackResult of the last run made here
        self.cache = None  # FlowCache of the shown tracks (None: opened from a folder)
        self.pillar_centres = None  # (T, 2, 2) px
        self.pillar_radius = None
        self.plot = None
        self.plot_dock = None
        self.tracks_layer = None
        self.pillar_tracks_layer = None
        self.discs_layer = None
        self._watched = None
        self._pending_edit = False
        self._new_cache = None
        holder = {"caches": []}
        self._cache_holder = holder
        self.destroyed.connect(lambda *_: _cleanup(holder))
        self.runner.finished.connect(self._after_task)
        self._show_backend()
        self._on_image_changed()

    # -- inputs ----------------------------------------------------------------------------------
    def _show_backend(self, *_):
        method = self.flow_form.widget("method").value
        for name in ("tvl1", "dis", "farneback"):
            if name in self.flow_form.sections:
                self.flow_form.section(name).setVisible(name == method)

    def _on_image_changed(self, *_):
        layer = self.image_picker.layer()
        if layer is None:
            return
        sub = L.eht_meta(layer.metadata)
        if sub.get("flow_params"):
            from ...core.flow import FlowParams

            try:
                self.flow_form.set_value(FlowParams.from_dict(sub["flow_params"]))
            except Exception:  # noqa: BLE001 - stale metadata: keep the defaults
                pass
            self._show_backend()
        if not self._out_dir_edited:
            self.out_dir.setText(str(default_run_folder(sub.get("path"), layer.name)))

    def _browse_out(self):
        path = QFileDialog.getExistingDirectory(self, "Results folder", self.out_dir.text())
        if path:
            self.out_dir.setText(path)
            self._out_dir_edited = True

    def results_folder(self) -> Path:
        text = self.out_dir.text().strip()
        if not text:
            img = self.image_picker.layer()
            text = str(default_run_folder(L.eht_meta(img.metadata).get("path") if img else None,
                                          img.name if img else "recording"))
            self.out_dir.setText(text)
        return Path(text).expanduser()

    def open_results_folder(self):
        from qtpy.QtCore import QUrl
        from qtpy.QtGui import QDesktopServices

        path = self.run_data.path if self.run_data is not None and self.run_data.path else self.results_folder()
        if Path(path).is_dir():
            QDesktopServices.openUrl(QUrl.fromLocalFile(str(path)))
        else:
            self.status.show_info(f"No results there yet: {path}")

    def flow_params(self):
        return self.flow_form.value()

    def set_flow_params(self, params):
        """Show ``params`` (a :class:`FlowParams`) in the flow form."""
        self.flow_form.set_value(params)
        self._show_backend()

    def session(self):
        """The inputs as a core ``Session`` (same content as Setup's session file)."""
        from ...core.errors import InputError
        from ...core.particles import GridParams
        from ...core.pillars import PillarParams
        from ...core.session import Session

        img = self.image_picker.layer()
        if img is None:
            raise InputError("Open a recording (File ▸ Open) or the sample (File ▸ Open Sample) first.")
        sub = L.eht_meta(img.metadata)
        fps, px = L.physical_from_layer(img.metadata, img.scale)
        if not fps:
            said = f" (the file says {sub['file_fps']:g} frames/s)" if sub.get("file_fps") else ""
            raise InputError(f"The frame rate is empty: enter it in 1. Setup ▸ frame rate{said}.")
        if not px:
            said = f" (the file says {sub['file_pixel_size_um']:g} µm/px)" if sub.get("file_pixel_size_um") else ""
            raise InputError(f"The pixel size is empty: enter it in 1. Setup ▸ pixel size{said}.")
        pp = PillarParams.from_dict(sub.get("pillar_params") or {})
        pil_layer = self.pillar_picker.layer()
        if pil_layer is not None and len(pil_layer.data):
            pil = L.pillars_from_points(pil_layer.data, pil_layer.features)
            pp = pp.replace(left=pil["left"], right=pil["right"])
        else:
            pp = pp.replace(left=None, right=None)
        roi_layer = self.roi_picker.layer()
        roi = L.roi_from_shapes(roi_layer.data) if roi_layer is not None and len(roi_layer.data) else None
        grid = GridParams.from_dict(sub["grid_params"]) if sub.get("grid_params") else GridParams()
        return Session(video=sub.get("path"), **L.chosen_planes(img.metadata), fps=fps, pixel_size_um=px, roi=roi, grid=grid, pillars=pp,
                       flow=self.flow_params(), beats=self.beat_form.value())

    def particle_grid(self):
        """The particle layer as a core ``ParticleGrid`` (None without particles: the pipeline
        then makes the default grid in the ROI)."""
        from ...core.particles import ParticleGrid

        layer = self.particles_picker.layer()
        if layer is None or len(layer.data) == 0:
            return None
        pos, ids, row_, col = L.particles_from_points(layer.data, layer.features)
        return ParticleGrid.from_points(pos, ids, row_, col,
                                        axis_yx=np.asarray(L.eht_meta(layer.metadata).get("axis_yx", (0.0, 1.0))))

    # -- run ---------------------------------------------------------------------------------------
    def run_tracking(self):
        """Start tracking in a worker; results arrive in :meth:`show_result`."""
        from ...core.errors import InputError
        from ...core.tracking import FlowCache

        if self.runner.running:
            self.status.show_warning("Busy: wait for the running step or cancel it.")
            return None
        try:
            session = self.session()
            img = self.image_picker.layer()
            video = L.video_from_layer(img.data, img.metadata, img.scale)
            particles = self.particle_grid()
            if session.roi is None and particles is None:
                raise InputError("No ROI and no particles: in 1. Setup press Suggest ROI (or Draw ROI), "
                                 "then Generate particles.")
            out = self.results_folder()
        except Exception as exc:  # noqa: BLE001 - user-facing input problem
            self.runner.report_error(exc)
            return None
        # a new cache for the new run; the shown tracks keep theirs until this run is complete
        self._new_cache = FlowCache(in_memory=_cache_bytes(video, session, particles) <= CACHE_IN_MEMORY_BYTES)
        self._cache_holder["caches"].append(self._new_cache)
        img.metadata = L.with_meta(img.metadata, flow_params=session.flow.to_dict())
        return self.runner.start(track_task, self.show_result, video, session, str(out), particles,
                                 self._new_cache, label="Tracking")

    # the button and the tests call run(); keep the name
    run = run_tracking

    def _after_task(self, state):
        if self._new_cache is not None and state != "done":  # cancelled or failed: drop the new cache
            self._drop_cache(self._new_cache)
        self._new_cache = None
        if self._pending_edit:
            self._pending_edit = False
            self.retrack()

    def _drop_cache(self, cache):
        try:
            cache.close()
        except Exception:  # noqa: BLE001
            pass
        if cache in self._cache_holder["caches"]:
            self._cache_holder["caches"].remove(cache)

    def show_result(self, result):
        """Main thread: make/update the layers and the plot dock from a TrackResult."""
        if self._new_cache is not None:
            if self.cache is not None and self.cache is not self._new_cache:
                self._drop_cache(self.cache)
            self.cache = self._new_cache
            self._new_cache = None
        self.result = result
        self.run_data = result.run
        self.tracks = result.run.tracks
        if result.pillars is not None:
            p = result.pillars
            self.pillar_centres = p.positions_px
            self.pillar_radius = p.radius_px
        else:
            self.pillar_centres = self.pillar_radius = None
        markers, metrics = beat_markers(result.beats)
        self._show_all(markers, metrics)
        q = self.tracks.quality
        n_doubt = int((q < DOUBTFUL_QUALITY).sum())
        self._report(
            f"{self.tracks.n_tracks} particles tracked over {self.tracks.n_frames} frames (rest frame "
            f"{self.tracks.reference_frame}); {n_doubt} doubtful (red ✕, quality < {DOUBTFUL_QUALITY:g}). "
            f"Results saved in {result.run.path}")

    def _report(self, text: str):
        """The run's outcome, with the quality warnings of the run (summary["warnings"]) when any."""
        warnings = [str(w) for w in (self.run_data.summary.get("warnings") or [])]
        if warnings:
            self.status.show_warning(text + "<br><b>Check:</b><br>⚠ " + "<br>⚠ ".join(warnings))
        else:
            self.status.show_ok(text)

    def adopt_run_layer(self, layer):
        """Show a run opened from its folder (File ▸ Open Folder or *Open results folder…*):
        plots, beat table, quality marks; edits then need a new run (the flow was not kept)."""
        from .._runfolder import pillar_centres_from_csv

        run = L.run_from_layer(layer)
        self.run_data = run
        self.tracks = run.tracks
        self.result = None
        if self.cache is not None:
            self._drop_cache(self.cache)
        self.cache = None
        self.tracks_layer = layer
        self.pillar_centres = pillar_centres_from_csv(Path(run.path) / "pillars.csv") if run.path else None
        self.pillar_radius = (run.summary.get("pillar_tracking") or {}).get("radius_px")
        for lyr in self.viewer.layers:
            r = L.role_of(lyr)
            if r == "pillar_tracks":
                self.pillar_tracks_layer = lyr
            elif r == "pillar_discs":
                self.discs_layer = lyr
        self._set_gain_box(L.eht_meta(layer.metadata).get("display_gain", 1))
        if run.path is not None:
            self.out_dir.setText(str(run.path))
            self._out_dir_edited = True
        markers, metrics = beat_markers_from_summary(run.summary)
        self._show_all(markers, metrics, redraw_layers=False)
        missing = L.eht_meta(layer.metadata).get("video_missing")
        if missing:
            self.status.show_warning(f"Results opened from {run.path}. The recording was not found (it was "
                                     f"{missing}): open it with File ▸ Open to see the video.")
        else:
            self._report(f"Results opened from {run.path}: {self.tracks.n_tracks} particles, "
                         f"{self.tracks.n_frames} frames. Run tracking again to edit particles.")

    def _show_all(self, markers, metrics, redraw_layers=True):
        if redraw_layers:
            self._draw_layers()
        self._ensure_plot()
        self.plot.set_run(self.tracks, self.run_data.force, markers, metrics)
        self._watch_particles()
        self._mark_quality(self.tracks)
        self.export_button.setEnabled(self.run_data.path is not None)
        self.movie_button.setEnabled(True)
        # show the rest frame: particle positions are rest positions in that frame
        try:
            step = list(self.viewer.dims.current_step)
            step[0] = int(self.tracks.reference_frame)
            self.viewer.dims.current_step = tuple(step)
        except Exception:  # noqa: BLE001
            pass

    # -- display ---------------------------------------------------------------------------------
    def gain(self) -> float:
        """The display magnification in use (automatic: from the tracks)."""
        g = self.gain_box.currentData()
        if g is None:
            return float(L.auto_gain(self.tracks)) if self.tracks is not None else 1.0
        return float(g)

    def _set_gain_box(self, gain):
        self.gain_box.blockSignals(True)
        i = self.gain_box.findData(int(gain)) if gain in (1, 5, 10, 20) else 0
        self.gain_box.setCurrentIndex(max(i, 0))
        self.gain_box.blockSignals(False)

    def _redraw_gain(self):
        if self.tracks is None:
            return
        self._draw_layers()
        self.gain_changed.emit(self.gain())

    def _draw_layers(self):
        g = self.gain()
        extra = {"run_dir": str(self.run_data.path) if self.run_data.path else None, "run": self.run_data}
        data, kwargs, _ = L.tracks_layer_data(self.tracks, name="VP tracks", extra_meta=extra, gain=g)
        self.tracks_layer = put_layer(self.viewer, self.tracks_layer, data, kwargs, "tracks")
        if self.pillar_centres is not None:
            data, kwargs, _ = pillar_tracks_layer_data(self.pillar_centres, self.tracks, g)
            self.pillar_tracks_layer = put_layer(self.viewer, self.pillar_tracks_layer, data, kwargs, "tracks")
            data, kwargs, _ = L.pillar_discs_data(self.pillar_centres, self.pillar_radius, self.tracks.reference_frame,
                                                  g, self.tracks.pixel_size_um, self.tracks.fps)
            self.discs_layer = put_layer(self.viewer, self.discs_layer, data, kwargs, "points")

    def _ensure_plot(self):
        from .plots import PlotDock

        if self.plot is None:
            self.plot = PlotDock(self.viewer)
            self.plot_dock = self.viewer.window.add_dock_widget(self.plot, name="EHT plots", area="bottom",
                                                                tabify=False)

    # -- particle edits -----------------------------------------------------------------------------
    def _watch_particles(self):
        layer = self.particles_picker.layer()
        if layer is None:  # the pipeline made the grid: show it so the user can edit it
            rest = self.tracks.positions_px[self.tracks.reference_frame]
            data, kwargs, _ = L.particles_layer_data(rest, self.tracks.track_id, self.tracks.row, self.tracks.col,
                                                     self.tracks.pixel_size_um)
            layer = self.viewer.add_points(data, **kwargs)
            self.particles_picker.set_layer(layer)
        if L.same_layer(self._watched, layer):
            return
        self._unwatch()
        layer.events.data.connect(self._on_particles_edited)
        layer.selected_data.events.items_changed.connect(self._on_selection)
        self._watched = layer

    def _unwatch(self):
        if self._watched is not None:
            for em, cb in ((self._watched.events.data, self._on_particles_edited),
                           (self._watched.selected_data.events.items_changed, self._on_selection)):
                try:
                    em.disconnect(cb)
                except Exception:  # noqa: BLE001
                    pass
        self._watched = None

    def _mark_quality(self, tracks):
        """Write each particle's tracking quality into the particle layer (feature ``quality``)
        and draw doubtful particles (quality < 0.5) as large red ✕."""
        layer = self._watched
        if layer is None or len(layer.data) == 0:
            return
        _, ids, _, _ = L.particles_from_points(layer.data, layer.features)
        q_by_id = dict(zip(tracks.track_id.tolist(), tracks.quality.tolist()))
        q = np.array([q_by_id.get(int(i), np.nan) for i in ids])
        feats = layer.features.copy()
        feats["quality"] = q
        layer.features = feats
        bad = q < DOUBTFUL_QUALITY
        layer.symbol = np.where(bad, "x", "disc").tolist()
        layer.face_color = np.where(bad[:, None], [[1.0, 0.15, 0.15, 1.0]], [list(_rgba(L.PARTICLE_COLOR))])
        layer.border_color = np.where(bad[:, None], [[1.0, 0.15, 0.15, 1.0]], [[0.0, 0.0, 0.0, 1.0]])
        size = np.asarray(layer.size, float).reshape(-1)
        base = float(np.median(size)) if size.size else 4.0
        layer.size = np.where(bad, 2.0 * base, base)

    def _on_selection(self, event=None):
        layer = self._watched
        if layer is None:
            return
        sel = sorted(layer.selected_data)
        ids = L.particles_from_points(layer.data, layer.features)[1][sel] if len(layer.data) else []
        if self.plot is not None:
            self.plot.set_selection(ids)
        self.selection_changed.emit(np.asarray(ids, int))

    def _on_particles_edited(self, event=None):
        action = str(getattr(event, "action", "changed"))
        if action.split(".")[-1].lower() not in ("added", "removed", "changed"):
            return  # "adding", "changing", ...: wait for the final event
        if not self.retrack_edits.isChecked():
            return
        self.retrack()

    def retrack(self):
        """Re-track the particles that differ from the tracks (worker; main thread updates)."""
        if self.tracks is None or self._watched is None:
            return None  # nothing tracked yet
        if self.runner.running:  # a run or another re-track: do it when that ends
            self._pending_edit = True
            return None
        if self.cache is None or not self.cache.complete:
            self.status.show_warning("These results were opened from their folder, so their optical flow was not "
                                     "kept: press Run tracking to track the edited particles.")
            return None
        layer = self._watched
        if len(layer.data) == 0:
            return None
        pos, ids, row_, col = L.particles_from_points(layer.data, layer.features)
        # write the ids given to hand-added points back, so they stay stable
        feats = layer.features
        if "id" not in feats or not np.array_equal(np.asarray(feats["id"]), ids):
            layer.features = {"id": ids, "row": row_, "col": col,
                              **{k: feats[k].to_numpy() for k in feats if k not in ("id", "row", "col")}}
        run_dir = self.run_data.path
        return self.runner.start(retrack_task, self._show_edit, self.tracks, self.cache, ids, pos, row_, col,
                                 run_dir, label="Re-tracking")

    def _show_edit(self, out):
        new, edits = out
        if edits.empty:
            self.status.show_info("Nothing to re-track.")
            return
        self.tracks = new
        self.run_data.tracks = new
        self._draw_layers()
        self._mark_quality(new)
        if self.plot is not None:
            self.plot.set_run(new, self.plot.force, self.plot.markers_s, self.plot.metrics)
        self.status.show_ok(
            f"Re-tracked {edits.moved.size} moved and {edits.added.size} added particle(s); "
            f"{edits.removed.size} removed (flow reused, tracks.csv updated).")

    # -- export ---------------------------------------------------------------------------------------
    def export(self, out_dir=None):
        """Copy the run folder (tracks.csv, force.csv, pillars.csv, beats.csv, summary.json,
        session.json) to ``out_dir`` (asks when None)."""
        if self.run_data is None or self.run_data.path is None:
            return None
        if out_dir is None:
            out_dir = QFileDialog.getExistingDirectory(self, "Save a copy of the results in")
            if not out_dir:
                return None
        return self.runner.start(export_task, lambda p: self.status.show_ok(f"Copy saved in {p}."),
                                 str(self.run_data.path), str(out_dir), label="Saving a copy")

    def default_movie_path(self) -> Path:
        """Beside the results folder (a file inside it would not belong to the run's manifest)."""
        base = Path(self.run_data.path) if self.run_data is not None and self.run_data.path else self.results_folder()
        return base.parent / f"{base.name.removesuffix('.eht-vp')}_overlay.mp4"

    def save_movie(self, out_path=None):
        """Write the overlay movie of the shown tracks (asks for the file when None)."""
        from ...core.movie import MovieParams

        if self.run_data is None:
            return None
        if out_path is None:
            out_path, _ = QFileDialog.getSaveFileName(self, "Save overlay movie", str(self.default_movie_path()),
                                                      "Movies (*.mp4 *.avi)")
            if not out_path:
                return None
        img = self.image_picker.layer()
        video = L.video_from_layer(img.data, img.metadata, img.scale) if img is not None else None
        params = MovieParams(magnify=float(self.gain()))
        return self.runner.start(movie_task, lambda p: self.status.show_ok(f"Movie saved: {p}"), self.run_data,
                                 str(out_path), video, params, label="Writing the movie")

    def closeEvent(self, event):  # noqa: N802
        self._unwatch()
        super().closeEvent(event)


def _rgba(color: str) -> tuple:
    from matplotlib.colors import to_rgba

    return to_rgba(color)


def _cleanup(holder):
    for cache in holder.get("caches", []):
        try:
            cache.close()
        except Exception:  # noqa: BLE001
            pass
