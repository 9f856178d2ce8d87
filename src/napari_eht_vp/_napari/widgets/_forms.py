"""Parameter forms built with magicgui from the stages' :class:`~napari_eht_vp.core.params.Params`.

One source of truth: a field's label, unit, tooltip, limits and whether it is an advanced
(solver) setting come from its :func:`~napari_eht_vp.core.params.ui` description in core.
A field without one still gets a form row: its label and unit from its name (``radius_px`` →
"radius (px)"), its tooltip from the class docstring, and it is shown under "Advanced".

* numbers → spin boxes with the field's limits; options → drop-down lists; yes/no → check boxes;
* a field that may be None (``float | None``) gets a check box saying what None means
  ("automatic", "unknown", "all") that disables the number while ticked;
* a nested ``Params`` (the TV-L1 settings inside the flow settings) becomes a folded section.

``value()`` returns a new, validated instance (the dataclass' own checks run); ``set_value()``
shows one.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import typing
from typing import Any

from qtpy.QtWidgets import QLabel, QVBoxLayout, QWidget

from ._base import form_layout

#: unit suffixes of field names (see docs/architecture.md: units in names)
_SUFFIX_UNITS = (
    ("_uN_s_per_um", "µN·s/µm"), ("_uN_per_um", "µN/µm"), ("_ms_per_mm", "ms/mm"), ("_kPa_s", "kPa·s"),
    ("_um_s", "µm/s"), ("_cm_s", "cm/s"), ("_kPa", "kPa"), ("_MPa", "MPa"), ("_uN", "µN"), ("_um", "µm"),
    ("_px", "px"), ("_hz", "Hz"), ("_Hz", "Hz"), ("_ms", "ms"), ("_s", "s"),
)


def _unwrap(hint):
    """(the type without None, whether None is allowed, the other union members)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    union_types = (typing.Union, getattr(__import__("types"), "UnionType", None))
    if origin in union_types:
        rest = [a for a in args if a is not type(None)]
        nullable = len(rest) < len(args)
        if len(rest) == 1:
            return rest[0], nullable, ()
        return Any, nullable, tuple(rest)
    return hint, False, ()


def name_label_unit(name: str) -> tuple[str, str]:
    """("radius", "px") from "radius_px": the fallback label and unit of an undescribed field."""
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)].replace("_", " ").strip(), unit
    return name.replace("_", " ").strip(), ""


def doc_entries(cls) -> dict[str, str]:
    """``{field: text}`` from a numpy-style class docstring ("name : text", "a, b : text",
    "a / b : text", continued on indented lines; numpydoc's typeless "a, b" line too, when every
    name on it is a field of ``cls``)."""
    doc = cls.__doc__ or ""
    fields = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    out: dict[str, str] = {}
    current: list[str] = []
    names: list[str] = []

    type_only = re.compile(r"^(?:str|int|float|bool|list|dict|tuple|None)(?:\s*\|\s*(?:str|int|float|bool|None))*$")

    def flush():
        if names:
            parts = [c for c in current if not type_only.match(c.strip())]
            text = " ".join(" ".join(parts).split())
            for n in names:
                out.setdefault(n, text)

    head = re.compile(r"^\s{0,8}([A-Za-z_][\w ,/]*?)\s+:\s+(.*)$")
    bare = re.compile(r"^\s{0,7}([A-Za-z_]\w*(?:\s*[,/]\s*[A-Za-z_]\w*)*)\s*$")  # "a, b" (no type)
    for line in doc.splitlines():
        m = head.match(line)
        b = None if m else bare.match(line)
        if m and all(re.fullmatch(r"[A-Za-z_]\w*", n.strip()) for n in re.split(r"[,/]", m[1])):
            flush()
            names = [n.strip() for n in re.split(r"[,/]", m[1])]
            current = [m[2]]
        elif b and fields and {n.strip() for n in re.split(r"[,/]", b[1])} <= fields:
            flush()
            names = [n.strip() for n in re.split(r"[,/]", b[1])]
            current = []
        elif names and line.strip() and line.startswith(" " * 8):
            current.append(line.strip())
        else:
            flush()
            names, current = [], []
    flush()
    return out


def _decimals_for(value, minimum: int = 3) -> int:
    try:
        v = abs(float(value))
    except (TypeError, ValueError):
        return minimum
    if v == 0 or not math.isfinite(v) or v >= 1:
        return minimum
    return int(min(10, max(minimum, 3 - math.floor(math.log10(v)))))


class Field:
    """One form row: a magicgui widget (plus the "None" check box) for one dataclass field."""

    def __init__(self, name: str, hint, value, info: dict):
        from magicgui import widgets as mw

        self.name = name
        self.info = info
        self.kind, self.nullable, self.union = _unwrap(hint)
        self.none_box = None
        label = info["label"]
        self.label = f"{label} ({info['unit']})" if info.get("unit") else label
        tooltip = info.get("help", "")
        choices = info.get("choices")
        if choices and not self.union:
            w = mw.ComboBox(choices=[(str(c), c) for c in choices])
            self.kind = "choice"
        elif self.union:  # e.g. "auto" | "none" | a number: typed text
            w = mw.LineEdit()
            self.kind = "text_or_number"
            if choices:
                tooltip = f"{tooltip} ({' / '.join(map(str, choices))}, or a number)".strip()
        elif self.kind is bool:
            w = mw.CheckBox()
        elif self.kind is int:
            w = mw.SpinBox(min=int(info.get("min", -10**9)), max=int(info.get("max", 10**9)),
                           step=int(info.get("step", 1)))
        elif self.kind is float:
            w = mw.FloatSpinBox(min=float(info.get("min", -1e12)), max=float(info.get("max", 1e12)))
            step = info.get("step")
            ref = value if isinstance(value, (int, float)) and value else (step or 0.1)
            w.native.setDecimals(_decimals_for(step if step else ref))
            w.native.setSingleStep(float(step) if step else 10 ** math.floor(math.log10(abs(ref))) / 2
                                   if ref else 0.1)
        elif self.kind is str:
            w = mw.LineEdit()
        else:  # lists, dicts: JSON text (only advanced fields are of this kind)
            w = mw.LineEdit()
            self.kind = "json"
            tooltip = f"{tooltip} (JSON, e.g. [0.8, 0.9])".strip()
        w.tooltip = tooltip or None
        self.editor = w
        if self.nullable:
            self.none_box = mw.CheckBox(text=info.get("none") or "automatic")
            self.none_box.tooltip = f"Ticked: {info.get('none') or 'automatic'}. Untick to enter a value."
            self.none_box.changed.connect(lambda on: setattr(self.editor, "enabled", not on))
            self.widget = mw.Container(widgets=[w, self.none_box], layout="horizontal", labels=False)
            self.widget.margins = (0, 0, 0, 0)
        else:
            self.widget = w
        self.widget.tooltip = tooltip or None
        self.set(value)

    def set(self, value):
        if self.none_box is not None:
            self.none_box.value = value is None
            self.editor.enabled = value is not None
            if value is None:
                return
        w = self.editor
        if self.kind == "choice":
            names = [c for c in w.choices]
            w.value = value if value in names else names[0]
        elif self.kind is bool:
            w.value = bool(value)
        elif self.kind is int:
            w.value = int(value)
        elif self.kind is float:
            need = _decimals_for(value)
            if need > w.native.decimals():
                w.native.setDecimals(need)
            w.value = float(value)
        elif self.kind in ("text_or_number",) or self.kind is str:
            w.value = str(value)
        else:
            w.value = json.dumps(value)

    def get(self):
        if self.none_box is not None and self.none_box.value:
            return None
        w = self.editor
        if self.kind == "text_or_number":
            text = str(w.value).strip()
            try:
                return float(text)
            except ValueError:
                return text
        if self.kind == "json":
            text = str(w.value).strip()
            return json.loads(text) if text else None
        if self.kind is int:
            return int(w.value)
        if self.kind is float:
            return float(w.value)
        return w.value


def _collapsible(title: str):
    """A folded section (superqt ``QCollapsible``) without the empty margins it has by default."""
    from superqt import QCollapsible

    col = QCollapsible(title)
    lay = col.layout()
    if lay is not None:
        lay.setContentsMargins(0, 0, 0, 0)
        lay.setSpacing(0)
    return col


class ParamsForm(QWidget):
    """A form editing one ``Params`` dataclass (see the module docstring).

    Parameters
    ----------
    params : an instance giving the class and the initial values.
    hidden : fields not shown (kept as they are in the last ``set_value``).
    overrides : ``{field: {ui keys}}`` for this form only (e.g. a different label in one panel);
        nested forms: ``{field: {"fields": {...}}}``.
    title_advanced : title of the folded section of advanced fields.
    """

    def __init__(self, params, hidden=(), overrides=None, title_advanced="Advanced", parent=None):
        super().__init__(parent)
        from ...core.params import Params, field_ui

        self._cls = type(params)
        self._current = params
        self.fields: dict[str, Field] = {}
        self.subforms: dict[str, ParamsForm] = {}
        self.sections: dict[str, Any] = {}
        overrides = overrides or {}
        hints = typing.get_type_hints(self._cls)
        docs = doc_entries(self._cls)
        outer = QVBoxLayout(self)
        outer.setContentsMargins(0, 0, 0, 0)
        main = form_layout()
        outer.addLayout(main)
        adv_form = None
        self.advanced = None
        for f in dataclasses.fields(self._cls):
            if f.name in hidden or f.name.startswith("_"):
                continue
            value = getattr(params, f.name)
            info = field_ui(self._cls, f.name)
            if not info:  # undescribed field: name, docstring, folded away
                label, unit = name_label_unit(f.name)
                info = {"label": label, "unit": unit, "help": docs.get(f.name, ""), "advanced": True}
            elif not info.get("help"):
                info["help"] = docs.get(f.name, "")
            extra = dict(overrides.get(f.name, {}))
            sub_over = extra.pop("fields", None)
            info.update(extra)
            if isinstance(value, Params):
                sub = ParamsForm(value, overrides=sub_over, title_advanced=f"More {info['label']} settings")
                self.subforms[f.name] = sub
                col = _collapsible(f"{info['label'][:1].upper()}{info['label'][1:]} settings")
                col.setToolTip(info.get("help", ""))
                col.addWidget(sub)
                col.collapse(animate=False) if info.get("advanced") else col.expand(animate=False)
                self.sections[f.name] = col
                outer.addWidget(col)
                continue
            field = Field(f.name, hints.get(f.name, type(value)), value, info)
            self.fields[f.name] = field
            label = QLabel(field.label)
            label.setToolTip(info.get("help", ""))
            if info.get("advanced"):
                if adv_form is None:
                    box = QWidget()
                    adv_form = form_layout(box)
                    adv_form.setContentsMargins(0, 0, 0, 0)
                    self.advanced = _collapsible(title_advanced)
                    self.advanced.addWidget(box)
                    self.advanced.collapse(animate=False)
                adv_form.addRow(label, field.widget.native)
            else:
                main.addRow(label, field.widget.native)
        if self.advanced is not None:
            outer.addWidget(self.advanced)

    # -- access --------------------------------------------------------------------------------
    def widget(self, name: str):
        """The magicgui widget of a field (``.value``, ``.changed``)."""
        return self.fields[name].editor

    editor = widget

    def field(self, name: str) -> Field:
        return self.fields[name]

    def section(self, name: str):
        """The folded section (superqt ``QCollapsible``) of the nested form ``name``."""
        return self.sections[name]

    def subform(self, name: str) -> "ParamsForm":
        return self.subforms[name]

    def value(self):
        """A new ``Params`` instance with the values shown (validated by the class; a refusal
        names the form's fields by their labels, see :meth:`in_words`)."""
        from ...core.errors import InputError

        changes = {name: fld.get() for name, fld in self.fields.items()}
        changes.update({name: sub.value() for name, sub in self.subforms.items()})
        try:
            return dataclasses.replace(self._current, **changes)
        except InputError as exc:
            raise self.in_words(exc) from exc

    def in_words(self, exc):
        """``exc`` with this form's field names ("E_max_kPa", or the error's own ``param``)
        replaced by their labels in quotes, as the user sees them; other errors unchanged."""
        from ...core.errors import InputError

        if type(exc) is not InputError:
            return exc
        params = exc.param if isinstance(exc.param, (tuple, list)) else (exc.param,)
        params = {str(p).rpartition(".")[2] for p in params if p is not None}  # "diagnose.alpha" -> "alpha"

        def label(m):
            name = m[0]
            fld = self.fields.get(name)
            if fld is None or ("_" not in name and name not in params):  # "rows" may be a plain word
                return name
            return f"“{fld.label}”"

        text = re.sub(r"(?<![\w.-])[A-Za-z_]\w*(?![\w-])", label, str(exc))
        return exc if text == str(exc) else InputError(text, param=exc.param)

    def set_value(self, params):
        self._current = params
        for name, fld in self.fields.items():
            fld.set(getattr(params, name))
        for name, sub in self.subforms.items():
            sub.set_value(getattr(params, name))
