"""Excel-friendly output: the CSV convention and the optional ``summary.xlsx``.

The CSVs of a run folder are plain RFC 4180 files: comma-separated, ``.`` as the decimal
mark, ASCII headers with the unit in each name (``force_uN``, ``disp_par_um``), UTF-8 without
a byte-order mark, ``\\n`` line ends. Every CSV reader (pandas, R, numpy, MATLAB, LibreOffice)
reads them as they are. Excel opened by double-click splits columns with the *list separator
of the system locale* — ``;`` where the decimal mark is ``,`` (German, French, … Windows) —
and then shows every row in one column. Writing ``;`` or a ``sep=,`` line would fix that one
reader and break the others, so the CSVs stay RFC 4180 and Excel users get
``summary.xlsx`` (typed numbers, no text parsing, correct in every locale) whenever
``openpyxl`` is installed (``pip install napari-eht-vp[excel]``). In Excel the CSVs open
correctly too with *Data ▸ From Text/CSV* (delimiter: comma).

openpyxl writes ~70 000 cells a second, so a long recording's per-VP and per-element tables
(``tracks.csv``, ``strain.csv``: 100 VPs × 1000 frames = 1.4 M cells) would take longer to copy
than the tracking itself. By default a CSV of more than :data:`XLSX_DEFAULT_MAX_ROWS` data rows
gets no sheet, only a line on the "summary" sheet that says so; ``eht-vp xlsx RUN_DIR --all``
(``max_rows=None``) writes every sheet.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

__all__ = ["write_summary_xlsx", "XLSX_SHEETS", "EXCEL_MAX_ROWS", "XLSX_DEFAULT_MAX_ROWS"]

#: CSV file → sheet name of summary.xlsx (in this order; absent files are skipped)
XLSX_SHEETS = (("force.csv", "force"), ("beats.csv", "beats"), ("beats_displacement.csv", "beats_displacement"),
               ("pillars.csv", "pillars"), ("shortening.csv", "shortening"), ("strain.csv", "strain"),
               ("tracks.csv", "tracks"))
#: rows per sheet in Excel (a longer table is cut with a note on the "summary" sheet)
EXCEL_MAX_ROWS = 1_048_576
#: by default, a CSV with more data rows than this gets no sheet (a note instead; the CSV is the
#: primary output): 25 000 rows = 100 VPs × 250 frames, ≈ 5 s of openpyxl for a 14-column table
XLSX_DEFAULT_MAX_ROWS = 25_000


def _value(s: str):
    if s == "":
        return None
    try:
        v = float(s)
    except ValueError:
        return s
    return int(v) if v.is_integer() and "." not in s and "e" not in s.lower() else v


def _flatten(d, prefix="") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, key + ".")
        elif isinstance(v, list) and len(v) > 20:
            out.append((key, f"[{len(v)} values: see summary.json]"))
        elif isinstance(v, (list, tuple)):
            out.append((key, json.dumps(v)))
        else:
            out.append((key, v))
    return out


def _n_data_rows(path: Path) -> int:
    """Data rows of a CSV (lines after the header; its rows hold no line breaks)."""
    n = 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            n += block.count(b"\n")
    return max(n - 1, 0)


def write_summary_xlsx(folder, path=None, max_rows: int | None = XLSX_DEFAULT_MAX_ROWS) -> Path | None:
    """Write ``summary.xlsx`` (a "summary" sheet of key/value pairs from summary.json, then one
    sheet per CSV of :data:`XLSX_SHEETS`) from the files in ``folder``; ``path`` default
    ``folder/summary.xlsx``. ``max_rows``: a CSV with more data rows gets no sheet but a note on
    the summary sheet (None: every sheet, up to Excel's row limit). Returns None (and writes
    nothing) when openpyxl is not installed."""
    try:
        from openpyxl import Workbook
    except ImportError:
        return None
    from .atomic import atomic_path

    folder = Path(folder)
    wb = Workbook(write_only=True)
    ws = wb.create_sheet("summary")
    ws.append(["key", "value"])
    notes = []
    if (folder / "summary.json").is_file():
        for k, v in _flatten(json.loads((folder / "summary.json").read_text())):
            ws.append([k, v if isinstance(v, (int, float, str, bool)) or v is None else str(v)])
    for name, sheet in XLSX_SHEETS:
        p = folder / name
        if not p.is_file():
            continue
        if max_rows is not None and (n := _n_data_rows(p)) > max_rows:
            notes.append(f"{name}: {n} rows, not copied here (more than {max_rows}); open the CSV with "
                         f"Data ▸ From Text/CSV, or write every sheet with the eht-vp xlsx command and its all-sheets "
                         f"option (Python: write_summary_xlsx(folder, max_rows=None))")
            continue
        s = wb.create_sheet(sheet)
        with open(p, newline="", encoding="utf-8") as fh:
            for i, row in enumerate(csv.reader(fh)):
                if i >= EXCEL_MAX_ROWS:
                    notes.append(f"{name}: cut at {EXCEL_MAX_ROWS} rows (Excel's limit); the CSV has them all")
                    break
                s.append(row if i == 0 else [_value(c) for c in row])
    for n in notes:
        ws.append(["note", n])
    out = Path(path) if path is not None else folder / "summary.xlsx"
    with atomic_path(out) as tmp:
        wb.save(tmp)
    return out
