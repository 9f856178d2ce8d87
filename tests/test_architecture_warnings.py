"""Every error and warning class lives in core/errors.py, is named in the architecture map's
errors row, and core warns only with its own warning classes, imported from there (issue 11
point 5; tests/core/test_errors.py checks that no class is defined elsewhere)."""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

from napari_eht_vp.core import errors
from napari_eht_vp.core.errors import EHTError, EHTWarning

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "src" / "napari_eht_vp" / "core"


def _classes() -> set[str]:
    return {n for n, c in vars(errors).items() if inspect.isclass(c) and c.__module__ == errors.__name__}


def test_every_class_and_helper_of_errors_py_is_exported():
    assert _classes() <= set(errors.__all__)
    assert {"EHTError", "InputError", "EHTWarning", "DataWarning", "PillarEdgeWarning"} <= _classes()
    for name in _classes():
        cls = getattr(errors, name)
        assert issubclass(cls, (EHTError, EHTWarning)), f"{name}: derive it from EHTError or EHTWarning"


def test_the_architecture_map_names_every_error_and_warning_class():
    text = (ROOT / "docs" / "architecture.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `core/errors.py` |"))
    named = set(re.findall(r"`(\w+)", row))
    missing = sorted(set(errors.__all__) - named)
    assert missing == [], f"docs/architecture.md, row core/errors.py: add {missing}"
    stale = sorted(n for n in named if n.endswith(("Error", "Warning")) and n not in errors.__all__)
    assert stale == [], f"docs/architecture.md, row core/errors.py names classes errors.py has not: {stale}"


def _category(call: ast.Call):
    """The warning class a ``warnings.warn(...)`` call uses: a name, ``"re-emitted"`` for
    ``warnings.warn(w.message, w.category)``, or None (a plain UserWarning)."""
    first = call.args[0] if call.args else None
    if isinstance(first, ast.Call) and isinstance(first.func, ast.Name):
        return first.func.id  # warnings.warn(SomeWarning(msg, param=...))
    cat = call.args[1] if len(call.args) > 1 else next((k.value for k in call.keywords if k.arg == "category"), None)
    if isinstance(cat, ast.Name):
        return cat.id
    if isinstance(cat, ast.Attribute) and cat.attr == "category":
        return "re-emitted"
    return None


def test_core_warns_only_with_its_own_warning_classes():
    bad, seen = [], set()
    for path in sorted(CORE.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        parts = path.relative_to(CORE.parent).with_suffix("").parts
        module = importlib.import_module(".".join(("napari_eht_vp", *parts[: -1 if parts[-1] == "__init__" else None])))
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "warn"
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "warnings"):
                continue
            name, where = _category(node), f"{path.relative_to(CORE)}:{node.lineno}"
            if name == "re-emitted":
                continue
            cls = getattr(errors, name, None) if name else None
            if not (inspect.isclass(cls) and issubclass(cls, EHTWarning)):
                bad.append(f"{where}: warns with {name or 'no category (UserWarning)'}")
            elif getattr(module, name, None) is not cls:
                bad.append(f"{where}: {name} is not the class of core/errors.py (import it from there)")
            else:
                seen.add(name)
    assert bad == [], "warn with a warning class of core/errors.py: " + ", ".join(bad)
    assert {"BeatWarning", "DataWarning", "NoStiffnessWarning", "ColorConversionWarning"} <= seen  # the scan works
    call = lambda src: ast.parse(src).body[0].value  # noqa: E731
    assert _category(call('warnings.warn("x")')) is None  # a plain UserWarning is found
    assert _category(call('warnings.warn("x", DataWarning, stacklevel=2)')) == "DataWarning"
    assert _category(call('warnings.warn(DataWarning("x", param="fps"))')) == "DataWarning"
