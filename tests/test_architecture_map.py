"""docs/architecture.md's module map is the map of core: one row per core module and package,
and each package's row names every module in it (issue 11: "update docs/architecture.md with the
new map")."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "src" / "napari_eht_vp" / "core"
ROW = re.compile(r"^\| `core/([\w./]+)` \|(.*)\|\s*$")


def _rows() -> dict[str, str]:
    text = (ROOT / "docs" / "architecture.md").read_text()
    return {m[1]: m[2] for m in map(ROW.match, text.splitlines()) if m}


def test_every_core_module_and_package_has_a_row():
    modules = {p.name for p in CORE.glob("*.py") if p.name != "__init__.py"}
    packages = {p.name + "/" for p in CORE.iterdir() if (p / "__init__.py").exists()}
    rows = set(_rows())
    assert {"errors.py", "frames.py", "session.py", "fit/"} <= rows  # the rows are read
    assert sorted(modules | packages) == sorted(rows), (
        f"docs/architecture.md: add rows for {sorted((modules | packages) - rows)}, "
        f"remove rows of {sorted(rows - modules - packages)}")


def test_each_package_row_names_its_modules():
    missing = []
    for name, desc in _rows().items():
        if name.endswith("/"):
            named = set(re.findall(r"`(\w+)", desc))
            missing += [f"core/{name}{p.stem}" for p in sorted((CORE / name).glob("*.py"))
                        if p.stem != "__init__" and p.stem not in named]
    assert missing == [], f"docs/architecture.md: name these modules in their package's row: {missing}"
