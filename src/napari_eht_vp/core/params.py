"""Serialisable parameter objects.

Each pipeline stage has one parameter dataclass deriving from :class:`Params`. They
round-trip through plain JSON-compatible dicts (``to_dict`` / ``from_dict``), which is
what the session file and ``summary.json`` store.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, TypeVar

from .errors import InputError

P = TypeVar("P", bound="Params")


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
    """Base class: a dataclass that converts to and from JSON-compatible dicts."""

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
                f"{cls.__name__}: unknown parameter(s) {unknown}; valid names are {sorted(fields)}."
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
