"""Excel-friendly output (issue 15): RFC 4180 CSVs with ASCII headers, and summary.xlsx with
typed numbers when openpyxl is installed (docs/reliability.md, core/excel.py)."""

from __future__ import annotations

import csv

import numpy as np
import pytest


def test_csvs_are_plain_rfc4180(small_run):
    for p in small_run.glob("*.csv"):
        raw = p.read_bytes()
        assert not raw.startswith(b"\xef\xbb\xbf") and b"\r\n" not in raw, p.name  # no BOM, \n line ends
        header = raw.split(b"\n", 1)[0].decode("ascii")  # ASCII header: units spelled uN, um
        assert ";" not in header and "," in header, p.name
        with open(p, newline="") as fh:
            rows = list(csv.reader(fh))
        assert len({len(r) for r in rows}) == 1, p.name  # one column count throughout


def test_summary_xlsx_holds_typed_numbers(small_run, tmp_path):
    openpyxl = pytest.importorskip("openpyxl")
    from napari_eht_vp.core.excel import write_summary_xlsx

    out = write_summary_xlsx(small_run, tmp_path / "summary.xlsx")
    wb = openpyxl.load_workbook(out, read_only=True)
    assert wb.sheetnames[0] == "summary" and {"force", "beats", "tracks", "pillars"} <= set(wb.sheetnames)
    summary = {r[0]: (r[1] if len(r) > 1 else None) for r in wb["summary"].iter_rows(min_row=2, values_only=True)}
    assert summary["fps"] == 50.0 and not isinstance(summary["fps"], str)  # a number, not text
    rows = list(wb["force"].iter_rows(values_only=True))
    with open(small_run / "force.csv", newline="") as fh:
        csv_rows = list(csv.reader(fh))
    assert list(rows[0]) == csv_rows[0] and len(rows) == len(csv_rows)
    np.testing.assert_allclose([r[-1] for r in rows[1:]], [float(r[-1]) for r in csv_rows[1:]])
    assert (small_run / "summary.xlsx").is_file()  # eht-vp track wrote one into the run folder too


def test_long_tables_get_a_note_unless_all_sheets_are_asked_for(small_run, tmp_path):
    openpyxl = pytest.importorskip("openpyxl")
    from napari_eht_vp.cli import main
    from napari_eht_vp.core.excel import write_summary_xlsx

    with open(small_run / "tracks.csv", newline="") as fh:
        n_tracks = sum(1 for _ in fh) - 1
    out = write_summary_xlsx(small_run, tmp_path / "short.xlsx", max_rows=n_tracks - 1)
    wb = openpyxl.load_workbook(out, read_only=True)
    assert "tracks" not in wb.sheetnames and "force" in wb.sheetnames
    notes = [r[1] for r in wb["summary"].iter_rows(min_row=2, values_only=True) if r[0] == "note"]
    assert any(n.startswith(f"tracks.csv: {n_tracks} rows, not copied") and "all-sheets option" in n for n in notes), notes
    assert main(["xlsx", str(small_run), "--all", "--out", str(tmp_path / "all.xlsx")]) == 0
    wb = openpyxl.load_workbook(tmp_path / "all.xlsx", read_only=True)
    assert len(list(wb["tracks"].iter_rows(values_only=True))) == n_tracks + 1
    assert main(["xlsx", str(tmp_path)]) == 2  # not a run folder: a clear error
