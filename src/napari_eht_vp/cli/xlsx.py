"""``eht-vp xlsx RUN_DIR [--all] [--out FILE]``: (re)write a run folder's ``summary.xlsx``.

``eht-vp track`` writes ``summary.xlsx`` itself, leaving out the sheets of long tables
(:data:`~napari_eht_vp.core.excel.XLSX_DEFAULT_MAX_ROWS`); ``--all`` copies every CSV.
"""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "xlsx", help="write summary.xlsx of a run folder (every sheet with --all)",
        description="Write summary.xlsx (typed numbers, for Excel in any locale) from the CSVs and summary.json of "
                    "RUN_DIR. Without --all, a CSV of more than %d data rows gets a note instead of a sheet."
                    % _default_rows(),
    )
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder written by 'eht-vp track'")
    p.add_argument("--all", action="store_true", dest="all_sheets",
                   help="copy every CSV, however long (openpyxl writes ~70 000 cells/s)")
    p.add_argument("--out", default=None, metavar="FILE", help="output file (default RUN_DIR/summary.xlsx)")
    p.set_defaults(func=_run)


def _default_rows() -> int:
    from ..core.excel import XLSX_DEFAULT_MAX_ROWS

    return XLSX_DEFAULT_MAX_ROWS


def _run(args) -> int:
    from pathlib import Path

    from ..core.errors import InputError
    from ..core.excel import write_summary_xlsx

    folder = Path(args.run_dir)
    if not (folder / "summary.json").is_file():
        raise InputError(f"{folder} is not a run folder (no summary.json): give the --out folder of 'eht-vp track'.")
    out = write_summary_xlsx(folder, args.out, max_rows=None if args.all_sheets else _default_rows())
    if out is None:
        raise InputError("summary.xlsx needs openpyxl: pip install 'napari-eht-vp[excel]'.")
    print(out)
    return 0
