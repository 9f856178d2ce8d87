"""Project hygiene: README's commands, CI script, science code free of Qt/napari."""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    return re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)


def test_ci_runs_readme_test_command_exactly():
    blocks = _readme_commands()
    test_cmd = next(b.strip() for b in blocks if "pytest" in b)
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert test_cmd in [line.strip() for line in ci], "'.ci/run' must run README.md's test command exactly"


def test_readme_has_demo_command():
    blocks = _readme_commands()
    assert any(b.strip().startswith("pip install -e . && eht-vp demo") for b in blocks)


def test_core_imports_neither_qt_nor_napari():
    offenders = []
    for path in (ROOT / "src" / "napari_eht_vp" / "core").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for n in names:
                top = n.split(".")[0]
                if top in {"napari", "qtpy", "PyQt5", "PyQt6", "PySide2", "PySide6", "magicgui", "superqt"}:
                    offenders.append(f"{path.relative_to(ROOT)}: {n}")
    assert not offenders, offenders


def test_no_qt_binding_in_runtime_dependencies():
    import tomllib

    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    for d in deps:
        name = re.split(r"[<>=\[ ;]", d)[0].lower()
        assert name not in {"pyqt5", "pyqt6", "pyside2", "pyside6"}, d
        assert "napari[" not in d.replace(" ", ""), d
