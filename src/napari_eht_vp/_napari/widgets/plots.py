"""Plot dock (below the canvas): tissue force and the displacement of selected particles over
time side by side, beat markers, and a per-beat metrics table on the right (matplotlib
``FigureCanvasQTAgg``).

It only draws plain data handed to it (``Tracks``, ``ForceTrace``, arrays); nothing is
computed here beyond selecting columns. A vertical line follows the viewer's current frame.
"""

from __future__ import annotations

import numpy as np
from qtpy.QtCore import Qt
from qtpy.QtWidgets import (
    QAbstractItemView, QHeaderView, QLabel, QSizePolicy, QSplitter, QTableWidget, QTableWidgetItem,
    QVBoxLayout, QWidget,
)

from ._mpl import qt_figure, style_axes_dark


class PlotDock(QWidget):
    """Force, ∥ and ⊥ displacement of the selected particles, beat markers, metrics table.

    Methods (all main-thread, plain data):
    ``set_run(tracks, force=None, markers_s=None, metrics=None)``,
    ``set_selection(track_ids)``, ``set_model_force(time_s, force_uN, label)``,
    ``set_frame(t)``.
    """

    def __init__(self, napari_viewer=None, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        # three plots side by side (the dock sits below the canvas), the beat table on the right
        self.fig, self.canvas, self.axes = qt_figure(1, height_in=2.6, n_cols=3, width_in=9.0)
        style_axes_dark(self.fig, self.axes)
        self.canvas.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.canvas.setMinimumHeight(180)
        self.canvas.setMinimumWidth(420)
        self.table = QTableWidget(0, 0)
        self.table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.setMinimumWidth(200)
        self.table.setToolTip("One row per beat: amplitude, time to peak, relaxation times (RT50, RT90), "
                              "duration and rate, from the force (or the displacement without a stiffness).")
        self.caption = QLabel("Run tracking to see force and displacement.")
        self.caption.setWordWrap(True)
        split = QSplitter(Qt.Orientation.Horizontal)
        split.addWidget(self.canvas)
        split.addWidget(self.table)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 1)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addWidget(self.caption)
        lay.addWidget(split, 1)
        self.tracks = None
        self.force = None
        self.markers_s: dict = {}
        self.metrics = None
        self.selection: np.ndarray | None = None
        self.model_force = None
        self._cursor_lines = []
        if napari_viewer is not None:
            napari_viewer.dims.events.current_step.connect(self._on_step)
            self.destroyed.connect(lambda *_: _safe_disconnect(napari_viewer.dims.events.current_step, self._on_step))
        self.setMinimumHeight(220)

    # -- data in ----------------------------------------------------------------------------------
    def set_run(self, tracks, force=None, markers_s: dict | None = None, metrics=None):
        self.tracks, self.force = tracks, force
        self.markers_s = dict(markers_s or {})
        self.metrics = metrics
        self.redraw()
        self.fill_table(metrics)

    def set_selection(self, track_ids):
        self.selection = None if track_ids is None else np.asarray(track_ids, int)
        self.redraw()

    def set_model_force(self, time_s, force_uN, label: str = "model"):
        self.model_force = None if time_s is None else (np.asarray(time_s), np.asarray(force_uN), label)
        self.redraw()

    def set_frame(self, t: int):
        if self.tracks is None:
            return
        x = t / self.tracks.fps
        for line in self._cursor_lines:
            line.set_xdata([x, x])
        self.canvas.draw_idle()

    def _on_step(self, event=None):
        try:
            step = self.viewer.dims.current_step
            if len(step) >= 3:
                self.set_frame(int(step[0]))
        except RuntimeError:  # widget deleted
            pass

    # -- drawing -----------------------------------------------------------------------------------
    def selected_index(self) -> np.ndarray:
        """Column indices (into the Tracks) of the selected particles."""
        if self.tracks is None:
            return np.zeros(0, int)
        if self.selection is None or self.selection.size == 0:
            return np.zeros(0, int)
        return np.flatnonzero(np.isin(self.tracks.track_id, self.selection))

    def redraw(self):
        ax_f, ax_par, ax_perp = self.axes
        for ax in self.axes:
            ax.clear()
        self._cursor_lines = []
        tr = self.tracks
        if tr is None:
            self.canvas.draw_idle()
            return
        t = tr.time_s
        # force (or pillar deflection when the stiffness is unknown)
        if self.force is not None:
            if self.force.has_force:
                ax_f.plot(self.force.time_s, self.force.force_uN, color="#e8e8e8", lw=1.5, label="tissue (measured)")
                ax_f.plot(self.force.time_s, self.force.force_left_uN, color="#ff7f0e", lw=0.8, alpha=0.7, label="left")
                ax_f.plot(self.force.time_s, self.force.force_right_uN, color="#1f77b4", lw=0.8, alpha=0.7, label="right")
                ax_f.set_ylabel("force (µN)", fontsize=8)
            else:
                ax_f.plot(self.force.time_s, self.force.deflection_left_um, color="#ff7f0e", lw=1, label="left")
                ax_f.plot(self.force.time_s, self.force.deflection_right_um, color="#1f77b4", lw=1, label="right")
                ax_f.set_ylabel("deflection (µm)", fontsize=8)
        else:
            ax_f.text(0.5, 0.5, "no pillar points: no force", ha="center", va="center",
                      transform=ax_f.transAxes, color="#a0a0a0")
        if self.model_force is not None:
            mt, mf, label = self.model_force
            ax_f.plot(mt, mf, color="#ff00ff", lw=1.2, ls="--", label=label)
        # displacements
        disp = tr.displacement_um
        par, perp = tr.split(disp)
        sel = self.selected_index()
        for ax, comp, name in ((ax_par, par, "∥ disp. (µm)"), (ax_perp, perp, "⊥ disp. (µm)")):
            lo, med, hi = np.percentile(comp, [10, 50, 90], axis=1)
            ax.fill_between(t, lo, hi, color="#00e5ff", alpha=0.15, lw=0, label="all 10–90 %")
            ax.plot(t, med, color="#00e5ff", lw=1, label="all (median)")
            for j, idx in enumerate(sel[:12]):
                ax.plot(t, comp[:, idx], lw=1, label=f"#{tr.track_id[idx]}" if j < 5 else None)
            ax.set_ylabel(name, fontsize=8)
        for ax in self.axes:
            ax.set_xlabel("time (s)", fontsize=8)
        for ax in self.axes:
            for name, style in (("onset", ":"), ("peak", "--")):
                for x in np.asarray(self.markers_s.get(name, []), float):
                    ax.axvline(x, color="#ffd700", lw=0.7, ls=style, alpha=0.8)
            self._cursor_lines.append(ax.axvline(0.0, color="#ffffff", lw=0.6, alpha=0.6))
        for ax in self.axes:
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6.5, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, frameon=False,
                          labelcolor="#d0d0d0", borderaxespad=0.1, handlelength=1.2, columnspacing=0.8)
        style_axes_dark(self.fig, self.axes)
        n_sel = len(sel)
        self.caption.setText(
            f"{tr.n_tracks} particles, {tr.n_frames} frames at {tr.fps:g} fps"
            + (f"; {n_sel} selected" if n_sel else "; select particles in the particle layer to plot them")
        )
        self._on_step()
        self.canvas.draw_idle()

    def fill_table(self, metrics):
        """Show a per-beat metrics table (DataFrame or dict of columns): the metrics a biologist
        reads first (rate, amplitude, time to peak, relaxation times), labels with units;
        incomplete or irregular beats in grey with the reason as tooltip; a beat's note (e.g. "only
        one beat: no beat-to-beat interval, rate unknown") is the tooltip of its row, and an empty
        rate or interval shows "–" with the reason."""
        if metrics is None:
            self.table.setRowCount(0)
            self.table.setColumnCount(0)
            return
        if hasattr(metrics, "to_dict") and hasattr(metrics, "columns"):
            cols = {str(c): list(metrics[c]) for c in metrics.columns}
        else:
            cols = {str(k): list(np.atleast_1d(np.asarray(v, dtype=object))) for k, v in dict(metrics).items()}
        unit = ""
        sig = [str(v) for v in cols.get("signal", [])]
        if sig:
            unit = {"force_uN": "µN", "deflection_um": "µm"}.get(sig[0], "µm" if "um" in sig[0] else "")
        names = [c for c in BEAT_FIRST if c in cols] + [c for c in cols if c not in BEAT_FIRST and c not in BEAT_HIDDEN]
        n = max((len(v) for v in cols.values()), default=0)
        self.table.setColumnCount(len(names))
        self.table.setRowCount(n)
        self.table.setHorizontalHeaderLabels([beat_header(c, unit) for c in names])
        from qtpy.QtGui import QColor

        for i in range(n):
            complete = bool(cols.get("complete", [True] * n)[i]) if "complete" in cols else True
            irregular = bool(cols.get("irregular", [False] * n)[i]) if "irregular" in cols else False
            note = str(cols["note"][i]) if "note" in cols and cols["note"][i] not in (None, "") else ""
            why = note
            if not complete or irregular:
                why = note or ("incomplete beat (cut by the recording's start or end)" if not complete
                               else "irregular beat")
            for j, name in enumerate(names):
                v = cols[name][i] if i < len(cols[name]) else ""
                text = _fmt(v)
                item = QTableWidgetItem(text)
                if not text and name in _RATE_COLUMNS:
                    item.setText("–")  # say why there is no rate (a lone beat has no interval)
                    item.setToolTip(note or "no interval to another beat: rate unknown")
                elif why:
                    item.setToolTip(why)
                if not complete or irregular:
                    item.setForeground(QColor("#8a8a8a"))
                self.table.setItem(i, j, item)


#: per-beat columns shown first, in this order
BEAT_FIRST = ("beat", "rate_bpm", "amplitude", "time_to_peak_s", "rt50_s", "rt90_s", "duration_50_s",
              "contraction_time_s", "peak_s")
#: per-beat columns that are empty without a beat-to-beat interval (their cell then says why)
_RATE_COLUMNS = ("rate_bpm", "rate_hz", "interval_s")
#: per-beat columns not shown as columns (they colour the rows or are in tooltips)
BEAT_HIDDEN = ("signal", "complete", "irregular", "note")
_BEAT_LABELS = {
    "beat": "beat", "rate_bpm": "rate\n(beats/min)", "rate_hz": "rate\n(Hz)", "amplitude": "amplitude",
    "peak_value": "peak", "diastolic": "diastolic\nat onset", "time_to_peak_s": "time to\npeak (s)",
    "contraction_time_s": "contraction\ntime (s)", "rt50_s": "RT50\n(s)", "rt90_s": "RT90\n(s)",
    "duration_50_s": "duration at\n50 % (s)", "duration_90_s": "duration at\n90 % (s)", "onset_s": "onset\n(s)",
    "peak_s": "peak at\n(s)", "interval_s": "interval\n(s)", "fwhm_s": "FWHM\n(s)",
}


def beat_header(name: str, unit: str = "") -> str:
    """Column header of a per-beat metric, with its unit."""
    if name in ("amplitude", "peak_value", "diastolic") and unit:
        return f"{_BEAT_LABELS[name]}\n({unit})"
    if name in _BEAT_LABELS:
        return _BEAT_LABELS[name]
    from ._forms import name_label_unit

    label, u = name_label_unit(name)
    return f"{label}\n({u})" if u else label


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def _safe_disconnect(emitter, cb):
    try:
        emitter.disconnect(cb)
    except Exception:  # noqa: BLE001
        pass
