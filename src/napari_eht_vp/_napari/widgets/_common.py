"""Building blocks shared by the widgets: layer pickers, a form for ``Params`` dataclasses,
and a task runner that executes core functions in a napari worker thread with a progress
bar and a Cancel button.

Threading rules (all widgets follow them): the computation runs in a
:func:`napari.qt.threading.create_worker` thread and receives only plain data (arrays,
``Params``); it reports progress through a callback that emits a Qt signal (delivered on
the main thread) and is cancelled by raising :class:`Cancelled` from that callback. Layers
are created and changed only in the ``returned`` handlers, on the main thread.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
import typing
from typing import Any, Callable

from qtpy.QtCore import QObject, Qt, Signal
from qtpy.QtWidgets import (
    QCheckBox, QComboBox, QDoubleSpinBox, QFormLayout, QHBoxLayout, QLabel, QLineEdit,
    QProgressBar, QPushButton, QSizePolicy, QSpinBox, QVBoxLayout, QWidget,
)

from .._layers import role_of, run_from_layer


class Cancelled(Exception):
    """Raised from a progress callback to stop a running computation."""


# -- layer pickers --------------------------------------------------------------------------------
class LayerPicker(QComboBox):
    """A combo box listing the viewer's layers of one type, kept up to date.

    ``role`` (optional) names the plugin role ("roi", "pillars", "particles", "tracks", ...);
    layers with that role are listed first and picked by default.
    """

    def __init__(self, viewer, layer_type, role: str | None = None, allow_none: bool = False, parent=None):
        super().__init__(parent)
        self.viewer = viewer
        self.layer_type = layer_type
        self.role = role
        self.allow_none = allow_none
        self.setSizeAdjustPolicy(QComboBox.SizeAdjustPolicy.AdjustToMinimumContentsLengthWithIcon)
        self.setMinimumContentsLength(8)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        ev = viewer.layers.events
        ev.inserted.connect(self._on_layers_changed)
        ev.removed.connect(self._on_layers_changed)
        ev.reordered.connect(self.refresh)
        self.destroyed.connect(lambda *_: _disconnect_all(ev, self._on_layers_changed, self.refresh))
        self.refresh()

    def _on_layers_changed(self, event=None):
        layer = getattr(event, "value", None)
        if layer is not None:
            try:
                layer.events.name.connect(self.refresh)
            except (AttributeError, RuntimeError):
                pass
        self.refresh()

    def candidates(self) -> list:
        layers = [lyr for lyr in self.viewer.layers if isinstance(lyr, self.layer_type)]
        if self.role:
            layers.sort(key=lambda lyr: role_of(lyr) != self.role)
        return layers

    def refresh(self, *_):
        try:
            current = self.layer()
        except RuntimeError:  # widget already deleted
            return
        self.blockSignals(True)
        self.clear()
        if self.allow_none:
            self.addItem("(none)", None)
        for lyr in self.candidates():
            self.addItem(lyr.name, lyr)
        idx = self.findData(current) if current is not None else -1
        if idx < 0 and self.role:
            for i in range(self.count()):
                lyr = self.itemData(i)
                if lyr is not None and role_of(lyr) == self.role:
                    idx = i
                    break
        if idx < 0:
            idx = 1 if (self.allow_none and self.count() > 1 and self.role is None) else 0
        self.setCurrentIndex(max(idx, 0))
        self.blockSignals(False)
        if self.layer() is not current:
            self.currentIndexChanged.emit(self.currentIndex())

    def layer(self):
        """The selected layer, or None."""
        if self.currentIndex() < 0:
            return None
        lyr = self.itemData(self.currentIndex())
        return lyr if lyr is not None and lyr in self.viewer.layers else None

    def set_layer(self, layer):
        self.refresh()
        idx = self.findData(layer)
        if idx >= 0:
            self.setCurrentIndex(idx)


def _disconnect_all(emitter_group, *callbacks):
    for name in ("inserted", "removed", "reordered"):
        em = getattr(emitter_group, name, None)
        for cb in callbacks:
            try:
                em.disconnect(cb)
            except Exception:  # noqa: BLE001 - already disconnected
                pass


# -- parameter forms ------------------------------------------------------------------------------
def _unwrap_optional(hint):
    args = typing.get_args(hint)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return (rest[0] if len(rest) == 1 else Any), True
    return hint, False


class _Field:
    """One editor row of a :class:`ParamsForm`."""

    def __init__(self, name, hint, value, choices=None, unit="", decimals=None, rng=None):
        self.name = name
        self.kind, self.optional = _unwrap_optional(hint)
        self.choices = choices
        self.none_box = None
        if choices:
            w = QComboBox()
            for c in choices:
                w.addItem(str(c), c)
        elif self.kind is bool:
            w = QCheckBox()
        elif self.kind is int:
            w = QSpinBox()
            lo, hi = rng or (-1_000_000, 1_000_000)
            w.setRange(int(lo), int(hi))
        elif self.kind is float:
            w = QDoubleSpinBox()
            lo, hi = rng or (-1e9, 1e9)
            w.setRange(lo, hi)
            w.setDecimals(decimals if decimals is not None else _auto_decimals(value))
            w.setSingleStep(_auto_step(value))
        elif self.kind is str:
            w = QLineEdit()
        else:  # lists, dicts, tuples: JSON text
            w = QLineEdit()
            self.kind = "json"
        if unit and hasattr(w, "setSuffix"):
            w.setSuffix(f" {unit}")
        self.editor = w
        if self.optional:
            self.none_box = QCheckBox("auto")
            self.none_box.toggled.connect(lambda on: self.editor.setEnabled(not on))
        self.set(value)

    def widget(self) -> QWidget:
        if self.none_box is None:
            return self.editor
        box = QWidget()
        lay = QHBoxLayout(box)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.editor, 1)
        lay.addWidget(self.none_box)
        return box

    def set(self, value):
        if self.none_box is not None:
            self.none_box.setChecked(value is None)
            self.editor.setEnabled(value is not None)
            if value is None:
                return
        w = self.editor
        if self.choices:
            i = w.findData(value)
            w.setCurrentIndex(i if i >= 0 else 0)
        elif self.kind is bool:
            w.setChecked(bool(value))
        elif self.kind is int:
            w.setValue(int(value))
        elif self.kind is float:
            w.setValue(float(value))
        elif self.kind is str:
            w.setText(str(value))
        else:
            w.setText(json.dumps(value))

    def get(self):
        if self.none_box is not None and self.none_box.isChecked():
            return None
        w = self.editor
        if self.choices:
            return w.currentData()
        if self.kind is bool:
            return w.isChecked()
        if self.kind is int:
            return int(w.value())
        if self.kind is float:
            return float(w.value())
        if self.kind is str:
            return w.text()
        text = w.text().strip()
        return json.loads(text) if text else None


def _auto_decimals(value) -> int:
    try:
        v = abs(float(value))
    except (TypeError, ValueError):
        return 3
    if v == 0 or v >= 1:
        return 3
    import math

    return min(8, max(3, 2 - int(math.floor(math.log10(v))) + 1))


def _auto_step(value) -> float:
    try:
        v = abs(float(value))
    except (TypeError, ValueError):
        return 0.1
    if v == 0:
        return 0.1
    import math

    return 10 ** math.floor(math.log10(v)) / 2


class ParamsForm(QWidget):
    """A form editing one :class:`napari_eht_vp.core.params.Params` dataclass.

    Scalars become spin boxes / check boxes / line edits (``None``-able fields get an "auto"
    check box); nested ``Params`` become sub-forms, collapsed (superqt ``QCollapsible``) when
    their name is in ``advanced``; other values (lists, dicts) are edited as JSON.
    ``value()`` returns a new instance; ``set_value()`` loads one.

    Parameters
    ----------
    params : an instance giving the types and the initial values.
    choices : ``{field: [allowed values]}`` for string options.
    units : ``{field: "µm"}`` suffixes shown in the editors.
    advanced : names of fields (nested or scalar) shown in a collapsed "Advanced" section.
    hidden : names of fields not shown (kept from the last ``set_value``).
    labels : ``{field: "label"}``.
    """

    def __init__(self, params, choices=None, units=None, advanced=(), hidden=(), labels=None,
                 ranges=None, parent=None, title_advanced="Advanced"):
        super().__init__(parent)
        from superqt import QCollapsible

        self._cls = type(params)
        self._current = params
        self._fields: dict[str, _Field] = {}
        self._subforms: dict[str, ParamsForm] = {}
        self._collapsible_by_name: dict = {}
        choices, units, labels, ranges = choices or {}, units or {}, labels or {}, ranges or {}
        hints = typing.get_type_hints(self._cls)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        main = QFormLayout()
        main.setFieldGrowthPolicy(QFormLayout.FieldGrowthPolicy.AllNonFixedFieldsGrow)
        outer.addLayout(main)
        adv_form = None
        self.collapsibles = []
        from ...core.params import Params

        for f in dataclasses.fields(self._cls):
            if f.name in hidden or f.name.startswith("_"):
                continue
            value = getattr(params, f.name)
            hint = hints.get(f.name, type(value))
            label = labels.get(f.name, f.name.replace("_", " ").strip())
            if isinstance(value, Params):
                sub = ParamsForm(value, choices=choices.get(f.name), units=units.get(f.name),
                                 ranges=ranges.get(f.name))
                self._subforms[f.name] = sub
                col = QCollapsible(f"{label} parameters")
                col.addWidget(sub)
                self._collapsible_by_name[f.name] = col
                col.collapse(animate=False) if f.name in advanced else col.expand(animate=False)
                self.collapsibles.append(col)
                outer.addWidget(col)
                continue
            field = _Field(f.name, hint, value, choices=choices.get(f.name), unit=units.get(f.name, ""),
                           rng=ranges.get(f.name))
            self._fields[f.name] = field
            if f.name in advanced:
                if adv_form is None:
                    adv_box = QWidget()
                    adv_form = QFormLayout(adv_box)
                    adv_form.setContentsMargins(0, 0, 0, 0)
                    col = QCollapsible(title_advanced)
                    col.addWidget(adv_box)
                    col.collapse(animate=False)
                    self.collapsibles.append(col)
                    self._adv_col = col
                adv_form.addRow(label, field.widget())
            else:
                main.addRow(label, field.widget())
        if adv_form is not None:
            outer.addWidget(self._adv_col)

    def editor(self, name: str) -> QWidget:
        """The editor widget of a scalar field (for tests and signal connections)."""
        return self._fields[name].editor

    def collapsible(self, name: str):
        """The superqt ``QCollapsible`` holding the nested form ``name``."""
        return self._collapsible_by_name[name]

    def subform(self, name: str) -> "ParamsForm":
        return self._subforms[name]

    def value(self):
        """A new ``Params`` instance with the values shown."""
        changes = {name: fld.get() for name, fld in self._fields.items()}
        changes.update({name: sub.value() for name, sub in self._subforms.items()})
        return dataclasses.replace(self._current, **changes)

    def set_value(self, params):
        self._current = params
        for name, fld in self._fields.items():
            fld.set(getattr(params, name))
        for name, sub in self._subforms.items():
            sub.set_value(getattr(params, name))


# -- running core functions in a worker ------------------------------------------------------------
class _ProgressRelay(QObject):
    progress = Signal(int, int, str)


class TaskRunner(QWidget):
    """Run button row + progress bar + Cancel for one background computation at a time.

    ``start(fn, on_done, *args, **kwargs)`` runs ``fn(*args, progress=cb, **kwargs)`` in a
    worker thread (``cb(done, total, message="")`` updates the bar and raises
    :class:`Cancelled` after Cancel). ``on_done(result)`` runs on the main thread. Errors
    are shown in the status line and as a napari notification.
    """

    finished = Signal(str)  # "done" | "cancelled" | "error"

    def __init__(self, parent=None):
        super().__init__(parent)
        self.bar = QProgressBar()
        self.bar.setRange(0, 1)
        self.bar.setValue(0)
        self.bar.setTextVisible(True)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setEnabled(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        self.status.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        row = QHBoxLayout()
        row.setContentsMargins(0, 0, 0, 0)
        row.addWidget(self.bar, 1)
        row.addWidget(self.cancel_button)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addLayout(row)
        lay.addWidget(self.status)
        self._relay = _ProgressRelay()
        self._relay.progress.connect(self._on_progress)
        self.worker = None
        self._cancel = threading.Event()
        self._buttons: list[QPushButton] = []
        self.last_error: BaseException | None = None
        self.last_state: str | None = None
        # stop the worker when this widget goes away (closure: no reference to self)
        holder = {"cancel": self._cancel, "runner": self}
        self.destroyed.connect(lambda *_: _stop(holder))
        self._holder = holder

    @property
    def running(self) -> bool:
        return self.worker is not None

    def lock_while_running(self, *buttons):
        """Buttons disabled while a task runs."""
        self._buttons.extend(buttons)

    def start(self, fn: Callable, on_done: Callable[[Any], None] | None, *args, label: str = "Working",
              **kwargs):
        from napari.qt.threading import create_worker

        if self.running:
            self.status.setText("Busy: wait for the running task or cancel it.")
            return None
        self._cancel = threading.Event()
        self._holder["cancel"] = self._cancel
        cancel = self._cancel
        relay = self._relay
        last = [0.0]

        def progress(done, total=None, message=""):
            if cancel.is_set():
                raise Cancelled()
            now = time.monotonic()
            if now - last[0] > 0.05 or (total and done >= total):
                last[0] = now
                relay.progress.emit(int(done), int(total or 0), str(message or ""))

        def call():
            return fn(*args, progress=progress, **kwargs)

        worker = create_worker(call, _start_thread=False, _ignore_errors=True)
        self.worker = worker
        self._holder["worker"] = worker
        self._label = label
        self.last_error = None
        self.bar.setRange(0, 0)  # busy until the first progress report
        self.status.setText(f"{label}…")
        self.cancel_button.setEnabled(True)
        for b in self._buttons:
            b.setEnabled(False)
        t0 = time.monotonic()

        outcome: dict = {}

        def finished():
            try:
                _finished()
            except RuntimeError:  # the widget was deleted meanwhile (viewer closed)
                pass

        def _finished():
            if self.worker is not worker:  # a stale worker (already handled)
                return
            self._finish()
            self.bar.setRange(0, 1)
            if "result" in outcome:
                self.bar.setValue(1)
                self.status.setText(f"{label}: done in {time.monotonic() - t0:.1f} s.")
                self.last_state = "done"
                if on_done is not None:
                    try:
                        on_done(outcome["result"])
                    except Exception as exc:  # noqa: BLE001 - show, don't crash the GUI
                        self._report_error(exc)
                        self.last_state = "error"
            elif "error" in outcome and not isinstance(outcome["error"], Cancelled):
                self.bar.setValue(0)
                self._report_error(outcome["error"])
                self.last_state = "error"
            else:  # cancelled (Cancelled raised, or the worker was asked to quit)
                self.bar.setValue(0)
                self.status.setText(f"{label}: cancelled.")
                self.last_state = "cancelled"
            self.finished.emit(self.last_state)

        worker.returned.connect(lambda r: outcome.__setitem__("result", r))
        worker.errored.connect(lambda e: outcome.__setitem__("error", e))
        worker.finished.connect(finished)
        worker.start()
        return worker

    def _report_error(self, exc):
        from ...core.errors import EHTError

        self.last_error = exc
        msg = str(exc) if isinstance(exc, EHTError) else f"{type(exc).__name__}: {exc}"
        self.status.setText(f"Error: {msg}")
        try:
            from napari.utils.notifications import show_error

            show_error(msg)
        except Exception:  # noqa: BLE001
            pass

    def _finish(self):
        self.worker = None
        self._holder.pop("worker", None)
        self.cancel_button.setEnabled(False)
        for b in self._buttons:
            b.setEnabled(True)

    def _on_progress(self, done, total, message):
        if total > 0:
            self.bar.setRange(0, total)
            self.bar.setValue(min(done, total))
        text = f"{self._label}: {message}" if message else f"{self._label}: {done}/{total}"
        self.status.setText(text)

    def cancel(self):
        """Ask the running computation to stop (at its next progress report)."""
        self._cancel.set()
        if self.worker is not None:
            self.status.setText(f"{self._label}: cancelling…")

    def stop(self, wait_s: float = 5.0):
        """Cancel and wait (bounded) for the worker thread to end; used on close."""
        _stop(self._holder, wait_s)


def _stop(holder: dict, wait_s: float = 5.0):
    holder["cancel"].set()
    worker = holder.get("worker")
    if worker is None:
        return
    try:
        worker.quit()
        worker.await_workers(msecs=int(wait_s * 1000))
    except (RuntimeError, AttributeError, TypeError):
        pass


def section_label(text: str) -> QLabel:
    lab = QLabel(f"<b>{text}</b>")
    lab.setContentsMargins(0, 6, 0, 0)
    return lab


class WorkflowWidget(QWidget):
    """Base of the four step widgets: holds the viewer and stops workers when the widget
    or the viewer closes."""

    def __init__(self, napari_viewer, parent=None):
        super().__init__(parent)
        self.viewer = napari_viewer
        self._runners: list[TaskRunner] = []
        try:
            napari_viewer.layers.events  # noqa: B018 - viewer sanity
        except AttributeError as exc:  # pragma: no cover
            raise TypeError("the widget needs a napari Viewer") from exc

    def set_body(self, body: QWidget):
        """Put the widget's content in a vertical scroll area that never scrolls sideways:
        the content follows the dock's width."""
        from qtpy.QtWidgets import QScrollArea

        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        scroll.setWidget(body)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        outer.addWidget(scroll)
        self.scroll = scroll

    def picked_run(self, picker: LayerPicker, runner: TaskRunner, *values: Callable[[], Any]):
        """``(run, *[v() for v in values])`` for the tracks layer chosen in ``picker``, or
        None after the error (no layer, a layer without a run, a bad form value) is shown in
        ``runner``."""
        layer = picker.layer()
        if layer is None:
            runner._report_error(ValueError("No tracks: run Track first (or open a run folder)."))
            return None
        try:
            run = run_from_layer(layer)
            return (run, *(v() for v in values))
        except Exception as exc:  # noqa: BLE001
            runner._report_error(exc)
            return None

    def add_runner(self) -> TaskRunner:
        r = TaskRunner()
        self._runners.append(r)
        return r

    def stop_workers(self):
        for r in self._runners:
            try:
                r.stop()
            except RuntimeError:
                pass

    def closeEvent(self, event):  # noqa: N802 - Qt API
        self.stop_workers()
        super().closeEvent(event)
