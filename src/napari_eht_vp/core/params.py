"""Serialisable parameter objects.

Each pipeline stage has one parameter dataclass deriving from :class:`Params`. They
round-trip through plain JSON-compatible dicts (``to_dict`` / ``from_dict``), which is
what the session file and ``summary.json`` store.

A field may describe itself for user interfaces with :func:`ui` (label, unit, help, limits,
whether it is an advanced setting): the napari forms are built from these descriptions, so
they are written once, next to the field they describe (:func:`field_ui` reads them).
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, ClassVar, TypeVar

from .errors import InputError

P = TypeVar("P", bound="Params")

#: the keys :func:`ui` stores in a field's metadata
UI_KEYS = ("label", "unit", "help", "min", "max", "step", "choices", "advanced", "none")


def ui(default: Any = dataclasses.MISSING, *, label: str, unit: str = "", help: str = "",
       min: float | None = None, max: float | None = None, step: float | None = None,
       choices: tuple | None = None, advanced: bool = False, none: str | None = None,
       default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field that describes itself for user interfaces.

    label : plain words (no unit), e.g. "pillar stiffness"; unit : e.g. "µN/µm" ("" if none).
    help : what the value does and when to change it (one or two sentences; a tooltip).
    min, max, step : limits and increment of a number; choices : allowed values of an option.
    advanced : a solver or expert setting (shown folded away).
    none : for a field that may be None, what None means ("automatic", "unknown", "all").
    """
    meta = {"label": label, "unit": unit, "help": help, "advanced": bool(advanced)}
    for key, value in (("min", min), ("max", max), ("step", step), ("choices", choices), ("none", none)):
        if value is not None:
            meta[key] = tuple(value) if key == "choices" else value
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def field_ui(cls, name: str) -> dict:
    """The :func:`ui` description of field ``name`` of a dataclass (``{}`` when it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return {k: f.metadata[k] for k in UI_KEYS if k in f.metadata}
    raise KeyError(f"{getattr(cls, '__name__', cls)} has no field {name!r}")


def _to_jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_to_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return value.tolist()
    return value


@dataclasses.dataclass
class Params:
    """Base class: a dataclass that converts to and from JSON-compatible dicts.

    ``param_prefix``: where the class's fields live for a session or a script ("grid",
    "pillars", "flow.tvl1", "model", "model.twitch", ...); a validation error about field ``f``
    carries ``param=cls.param_of("f")`` (``"grid.rows"``), which the CLI maps to a flag and the
    GUI to a field (:func:`napari_eht_vp.core.errors.user_message`).
    """

    param_prefix: ClassVar[str] = ""

    @classmethod
    def param_of(cls, name: str) -> str:
        """The ``param`` of field ``name`` in errors (``"<param_prefix>.<name>"``)."""
        return f"{cls.param_prefix}.{name}" if cls.param_prefix else name

    def to_dict(self) -> dict:
        return _to_jsonable(self)

    @classmethod
    def from_dict(cls: type[P], data: dict | None) -> P:
        if data is None:
            return cls()
        if isinstance(data, cls):
            return data
        if not isinstance(data, dict):
            raise InputError(f"{cls.__name__}: expected a JSON object (dict), got {type(data).__name__}.")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise InputError(
                f"{cls.__name__}: unknown parameter(s) {unknown}; valid names are {sorted(fields)}.",
                param=(None if not cls.param_prefix else cls.param_of(unknown[0]) if len(unknown) == 1
                       else tuple(cls.param_of(k) for k in unknown)),
            )
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for name, value in data.items():
            hint = hints.get(name)
            if isinstance(hint, type) and issubclass(hint, Params) and isinstance(value, dict):
                value = hint.from_dict(value)
            kwargs[name] = value
        return cls(**kwargs)

    def replace(self: P, **changes) -> P:
        return dataclasses.replace(self, **changes)
