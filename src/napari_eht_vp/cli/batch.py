"""``eht-vp batch INPUTS... --out DIR``: track many recordings on dask, one run folder each, plus
``DIR/summary.csv`` (see :mod:`napari_eht_vp.core.batch` for the inputs, the per-recording
files, the columns and re-runs).

Prints the path of ``summary.csv``; the exit status is 0 when every recording succeeded, 1 when
some failed (their rows say why).
"""

from __future__ import annotations

import argparse
import logging
import sys

from ._help import DefaultsOnceFormatter
from ._progress import Progress


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "batch",
        help="track many recordings (on dask), one run folder each and a summary.csv",
        description="Track every recording of INPUTS (recordings, folders of recordings, session files) with the "
                    "same settings into DIR/<name>/ run folders and write DIR/summary.csv (one row per recording). "
                    "A failing recording is reported in its row; a re-run skips complete run folders.",
        formatter_class=DefaultsOnceFormatter,
    )
    p.add_argument("inputs", nargs="+", help="recordings, folders of recordings, or session files")
    p.add_argument("--out", required=True, help="output folder (run folders and summary.csv)")
    p.add_argument("--session", default=None, help="shared session file (settings for every recording)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running dask.distributed scheduler (default: start a local cluster)")
    p.add_argument("--workers", type=int, default=None, help="local cluster: worker processes (default: CPUs)")
    p.add_argument("--loop", action="store_true", help="also run the closed loop (fit, diagnose, refit) per run, with the "
                        "options of the run's session (its 'fit'/'diagnose' entries, e.g. an E prior; else the "
                        "defaults)")
    p.add_argument("--auto-roi", action="store_true", dest="auto_roi",
                   help="suggest the ROI from the video where no ROI is given")
    p.add_argument("--rows", type=int, default=None, help="VP grid rows")
    p.add_argument("--cols", type=int, default=None, help="VP grid columns")
    p.add_argument("--fps", type=float, default=None, help="frame rate, frames/s (overrides the files)")
    p.add_argument("--pixel-size", type=float, default=None, dest="pixel_size", help="pixel size, µm/px")
    p.add_argument("--pillar-stiffness", type=float, default=None, dest="pillar_stiffness",
                   help="pillar stiffness, µN/µm")
    p.add_argument("--method", choices=("tvl1", "dis", "farneback"), default=None, help="optical flow")
    p.add_argument("--no-figures", action="store_true", dest="no_figures", help="no PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def settings_from_args(args) -> dict:
    """The shared settings of :func:`core.batch.run_one` from the parsed flags."""
    from ..core.session import Session

    grid = {k: v for k, v in (("rows", args.rows), ("cols", args.cols)) if v is not None}
    if grid:
        grid["spacing_um"] = None
    return {
        "session": Session.load(args.session).to_dict() if args.session else None,
        "auto_roi": bool(args.auto_roi), "loop": bool(args.loop), "figures": not args.no_figures,
        "overrides": {"grid": grid or None, "flow": {"method": args.method} if args.method else None,
                      "fps": args.fps, "pixel_size_um": args.pixel_size,
                      "pillar_stiffness_uN_per_um": args.pillar_stiffness},
    }


def run(args) -> int:
    from pathlib import Path

    from ..core.batch import find_inputs, run_batch
    from ..core.outdir import check_output_folder

    check_output_folder(args.out)  # before starting a cluster
    jobs = find_inputs(args.inputs)
    # the package's messages (not dask's scheduler/nanny chatter: the root logger stays as it is)
    pkg_log, handler = logging.getLogger("napari_eht_vp"), None
    if not args.quiet:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("eht-vp batch: %(message)s"))
        pkg_log.addHandler(handler)
        level = pkg_log.level
        pkg_log.setLevel(logging.INFO)  # setLevel, not .level =: it clears the loggers' isEnabledFor caches
    try:
        # a bar on a terminal, plain "recordings: 2/4 recordings (50 %)" lines when piped (as every command)
        with Progress("recordings", unit="recording", enabled=not args.quiet) as progress:
            rows = run_batch(jobs, args.out, settings_from_args(args), scheduler=args.scheduler,
                             workers=args.workers, progress=progress)
    finally:
        if handler is not None:
            pkg_log.removeHandler(handler)
            pkg_log.setLevel(level)
    failed = [r for r in rows if r.get("status") != "done"]
    for r in failed:
        print(f"eht-vp batch: {r['name']}: {r.get('error')}", file=sys.stderr)
    print(str(Path(args.out) / "summary.csv"))
    return 1 if failed else 0
