"""Many recordings at once, on dask: one run folder per recording and a ``summary.csv``.

:func:`find_inputs` turns the inputs (recordings, folders of recordings, session files) into
jobs; :func:`run_batch` runs :func:`run_one` for every job on a ``dask.distributed`` cluster (a
local one by default, or an existing scheduler by address) and writes ``summary.csv`` — one row
per recording (:data:`SUMMARY_COLUMNS`) — after every finished recording.

Per-recording inputs
--------------------
A session file given as an input holds everything (its video path included). For a recording
file ``X.tif`` the files ``X.session.json``, ``X.roi.json`` and ``X.pillars.json`` beside it are
used when present, and, when the recording is the only one in its folder, ``session.json``,
``roi.json`` and ``pillars.json`` there (the layout ``eht-vp synth`` writes). Shared settings —
one session file and command-line overrides (grid, fps, pixel size, stiffness, flow method,
automatic ROI) — fill in the rest; the per-recording files win over the shared session, the
explicit overrides over both.

Failures and re-runs
--------------------
:func:`run_one` never raises: a recording that fails is reported in its row (``status``
``failed`` and the error) and the others go on. Each finished recording leaves ``batch.json``
in its run folder, written last; a re-run skips recordings whose ``batch.json`` says ``done``
(with the loop, when ``loop=True``) and reuses their row; a finished run that now also asks
for the loop keeps its tracks and runs the loop only.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import threading
import time
import traceback
from pathlib import Path
from typing import Callable

from .errors import InputError

__all__ = ["SUMMARY_COLUMNS", "BatchJob", "find_inputs", "run_one", "run_batch", "summary_row",
           "write_summary_csv"]

log = logging.getLogger("napari_eht_vp.batch")

#: columns of summary.csv (units in the names)
SUMMARY_COLUMNS = (
    "name", "file", "status", "error", "frames", "fps", "pixel_size_um", "beats", "rate_hz",
    "peak_force_uN", "active_force_uN", "time_to_peak_s", "contraction_time_s", "rt50_s", "rt90_s",
    "duration_50_s", "peak_displacement_um", "quality_median", "n_doubtful", "flags",
    "loop_verdict", "loop_rms_before_um", "loop_rms_after_um", "loop_heldout_before_um", "loop_heldout_after_um",
    "run_dir", "time_s",
)
_VIDEO_SUFFIXES = {".tif", ".tiff", ".avi", ".mp4", ".mov", ".mkv", ".nd2", ".czi", ".ome.tif"}
MARKER = "batch.json"


class BatchJob(dict):
    """One recording: ``name`` (its run folder), ``video``, and optional ``session``, ``roi``
    and ``pillars`` files (paths as str). A dict, so that it travels to dask workers as is."""


def _is_recording_file(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in _VIDEO_SUFFIXES


def _n_pages(p: Path) -> int:
    if p.suffix.lower() not in (".tif", ".tiff"):
        return 2
    try:
        import tifffile

        with tifffile.TiffFile(str(p)) as tf:
            return len(tf.series[0].pages) if tf.series else len(tf.pages)
    except Exception:  # noqa: BLE001 - unreadable files become jobs that fail with the reader's error
        return 2


def _sidecars(video: Path, alone: bool) -> dict:
    out = {}
    for key in ("session", "roi", "pillars"):
        own = video.with_name(f"{video.stem}.{key}.json")
        folder = video.parent / f"{key}.json"
        if own.is_file():
            out[key] = str(own)
        elif alone and folder.is_file():
            out[key] = str(folder)
    return out


def _folder_jobs(d: Path) -> list[dict]:
    files = sorted(p for p in d.iterdir() if _is_recording_file(p))
    tiffs = [p for p in files if p.suffix.lower() in (".tif", ".tiff")]
    if len(tiffs) >= 2 and len(tiffs) == len(files) and _n_pages(tiffs[0]) == 1:
        return [{"video": str(d), **_sidecars(d / "video", True)}]  # a folder of single frames
    if files:
        return [{"video": str(p), **_sidecars(p, len(files) == 1)} for p in files]
    jobs = []
    for sub in sorted(p for p in d.iterdir() if p.is_dir()):
        sub_files = [p for p in sub.iterdir() if _is_recording_file(p)]
        if sub_files:
            jobs.extend(_folder_jobs(sub))
    return jobs


def find_inputs(inputs) -> list[BatchJob]:
    """Jobs for recordings, folders of recordings (or of recording folders, one level down) and
    session files. Raises :class:`InputError` for a path that does not exist or holds nothing."""
    jobs: list[dict] = []
    for item in inputs:
        p = Path(item)
        if not p.exists():
            raise InputError(f"{p}: no such file or folder (batch inputs are recordings, folders or session files).")
        if p.is_file() and p.suffix.lower() == ".json":
            jobs.append({"session": str(p), "video": None, "label": p.stem})
        elif p.is_dir():
            found = _folder_jobs(p)
            if not found:
                raise InputError(f"{p}: holds no recording (TIFF, AVI, MP4, … or a folder of TIFF frames).")
            jobs.extend(found)
        else:
            jobs.append({"video": str(p), **_sidecars(p, sum(_is_recording_file(q) for q in p.parent.iterdir()) == 1)})
    # run-folder names: the file stem, made unique with the parent folder, then a counter
    names: dict[str, int] = {}
    out = []
    for j in jobs:
        src = Path(j.get("video") or j["session"])
        base = j.pop("label", None) or (src.parent.name if src.stem == "video" and src.parent.name else src.stem)
        name = base
        if name in names:
            name = f"{src.parent.name}-{base}" if src.parent.name else base
        while name in names:
            names[base] = names.get(base, 1) + 1
            name = f"{base}-{names[base]}"
        names[name] = 1
        out.append(BatchJob(name=name, **j))
    return out


# -- one recording ---------------------------------------------------------------------------

def loop_options(run_dir) -> tuple:
    """(:class:`FitOptions`, :class:`DiagnoseOptions`) of a tracked run folder: its session's
    ``fit`` / ``diagnose`` (the job's session, e.g. a user's E prior), else the defaults."""
    from .session import Session

    path = Path(run_dir) / "session.json"
    s = Session.load(path) if path.is_file() else Session()
    return s.fit_options(), s.diagnose_options()


def _session_for(job: dict, settings: dict):
    from .flow import FlowParams
    from .pillars import PillarParams
    from .session import Session

    shared = settings.get("session")
    s = Session.from_dict(shared) if shared else Session()
    s.video = s.roi = s.particles = None
    if job.get("session"):
        own = Session.load(job["session"])
        s = own if own.video else own.replace(video=job.get("video"))
    if job.get("video"):
        s.video = job["video"]
    if s.video is None:
        raise InputError(f"{job.get('session')}: the session names no video.")
    if job.get("roi"):
        from .inputs import read_roi_json

        s.roi = read_roi_json(job["roi"])
        s.particles = None
    if job.get("pillars"):
        from .inputs import read_pillars_json

        pts = read_pillars_json(job["pillars"])
        s.pillars = (s.pillars or PillarParams()).replace(left=pts["left"], right=pts["right"])
    o = settings.get("overrides") or {}
    if o.get("grid"):
        s.grid = s.grid.replace(**o["grid"])
        s.particles = None
    if o.get("flow"):
        s.flow = FlowParams.from_dict({**s.flow.to_dict(), **o["flow"]})
    if o.get("pillar_stiffness_uN_per_um") is not None:
        s.pillars = s.pillars.replace(stiffness_uN_per_um=float(o["pillar_stiffness_uN_per_um"]))
    for key in ("fps", "pixel_size_um"):
        if o.get(key) is not None:
            setattr(s, key, float(o[key]))
    return s


def summary_row(run_dir, name: str = "", file: str = "", loop_report=None, time_s: float | None = None) -> dict:
    """The summary.csv row of a finished run folder (and of its loop report, if any)."""
    run_dir = Path(run_dir)
    s = json.loads((run_dir / "summary.json").read_text())
    m = s.get("metrics") or {}
    main = m.get("force") or m.get("deflection") or m.get("displacement") or {}
    disp = m.get("displacement") or {}
    q = s.get("quality") or {}
    flags = []
    if q.get("n_doubtful"):
        flags.append(f"doubtful_vps={q['n_doubtful']}")
    if (s.get("reference_info") or {}).get("starts_at_rest") is False:
        flags.append("starts_moving")
    if not s.get("pillars"):
        flags.append("no_pillars")
    elif "force" not in m:
        flags.append("no_stiffness")
    bg = s.get("background") or {}
    if bg.get("max_px") is not None and bg["max_px"] > 0.5:
        flags.append(f"background_motion_px={bg['max_px']:.2f}")
    if not main.get("n_beats"):
        flags.append("no_beats")
    row = {
        "name": name, "file": file, "status": "done", "error": "",
        "frames": (s.get("video") or {}).get("n_frames"), "fps": s.get("fps"), "pixel_size_um": s.get("pixel_size_um"),
        "beats": main.get("n_beats"), "rate_hz": main.get("rate_hz"),
        "peak_force_uN": (m.get("force") or {}).get("peak_value"),
        "active_force_uN": (m.get("force") or {}).get("amplitude"),
        "time_to_peak_s": main.get("time_to_peak_s"), "contraction_time_s": main.get("contraction_time_s"),
        "rt50_s": main.get("rt50_s"), "rt90_s": main.get("rt90_s"), "duration_50_s": main.get("duration_50_s"),
        "peak_displacement_um": disp.get("peak_value"), "quality_median": q.get("median"),
        "n_doubtful": q.get("n_doubtful"), "flags": ";".join(flags), "run_dir": str(run_dir),
        "time_s": None if time_s is None else round(float(time_s), 2),
    }
    if loop_report is not None:
        row.update(loop_verdict=loop_report.get("verdict"), loop_rms_before_um=loop_report.get("rms_before_um"),
                   loop_rms_after_um=loop_report.get("rms_after_um"),
                   loop_heldout_before_um=loop_report.get("heldout_rms_before_um"),
                   loop_heldout_after_um=loop_report.get("heldout_rms_after_um"))
    return row


def _marker(run_dir: Path) -> dict | None:
    try:
        return json.loads((run_dir / MARKER).read_text())
    except (OSError, ValueError):
        return None


_IMPORT_LOCK = threading.Lock()


def _import_once() -> None:
    """The tracking pipeline and matplotlib imported under a lock: the scheduler's worker threads
    start recordings at the same time, and a thread that imports matplotlib while another is
    still initialising it can get the half-initialised module ("partially initialized module
    'matplotlib' has no attribute 'rcParams'")."""
    with _IMPORT_LOCK:
        import matplotlib.backends.backend_agg  # noqa: F401, PLC0415
        import matplotlib.collections  # noqa: F401, PLC0415
        import matplotlib.figure  # noqa: F401, PLC0415
        import matplotlib.path  # noqa: F401, PLC0415

        from . import figures, pipeline  # noqa: F401, PLC0415


def run_one(job: dict, out_dir, settings: dict | None = None) -> dict:
    """Track one recording into ``out_dir/<job name>`` (and run the closed loop with
    ``settings["loop"]``); return its summary row. Never raises: errors go into the row."""
    from .atomic import atomic_write_text

    settings = settings or {}
    name = job["name"]
    run_dir = Path(out_dir) / name
    file = job.get("video") or job.get("session") or ""
    want_loop = bool(settings.get("loop"))
    done = _marker(run_dir)
    tracked = bool(done and done.get("status") == "done")
    if tracked and (not want_loop or done.get("row", {}).get("loop_verdict")):
        log.info("%s: complete, skipped", name)
        return {**done["row"], "skipped": True}
    t0 = time.perf_counter()
    stage = "settings"
    try:
        _import_once()
        if not tracked:  # (a tracked run that now also wants the loop keeps its tracks)
            session = _session_for(job, settings)
            stage = "track"
            log.info("%s: tracking %s", name, session.video)
            from .pipeline import run_track

            run_track(session=session, out_dir=run_dir, auto_roi=bool(settings.get("auto_roi")),
                      figures=bool(settings.get("figures", True)))
        loop = None
        if want_loop:
            stage = "loop"
            log.info("%s: closed loop", name)
            from .fit import run_loop
            from .fit.report import write_report
            from .rundir import read_run

            fopt, dopt = loop_options(run_dir)
            rep = run_loop(read_run(run_dir), fopt, diagnose_options=dopt)
            write_report(rep, run_dir / "loop", figures=bool(settings.get("figures", True)))
            loop = {"verdict": rep.verdict, "rms_before_um": rep.rms_before_um, "rms_after_um": rep.rms_after_um,
                    "heldout_rms_before_um": rep.heldout_rms_before_um,
                    "heldout_rms_after_um": rep.heldout_rms_after_um}
        row = summary_row(run_dir, name, file, loop, time.perf_counter() - t0)
        atomic_write_text(run_dir / MARKER, json.dumps({"status": "done", "row": row}, indent=1, default=str) + "\n")
        log.info("%s: done in %.1f s", name, row["time_s"])
        return row
    except Exception as exc:  # noqa: BLE001 - one recording's failure is reported, never raised
        msg = f"{stage}: {type(exc).__name__}: {exc}"
        log.warning("%s: failed (%s)", name, msg)
        log.debug("%s", traceback.format_exc())
        return {"name": name, "file": file, "status": "failed", "error": msg, "run_dir": str(run_dir),
                "time_s": round(time.perf_counter() - t0, 2)}


# -- many recordings -------------------------------------------------------------------------

def write_summary_csv(path, rows) -> Path:
    """``summary.csv`` (one row per recording, :data:`SUMMARY_COLUMNS`), written atomically."""
    from .atomic import atomic_write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in sorted(rows, key=lambda r: r.get("name", "")):
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_COLUMNS})
    return atomic_write_text(path, buf.getvalue())


def run_batch(inputs, out_dir, settings: dict | None = None, *, scheduler: str | None = None,
              workers: int | None = None, client=None,
              progress: Callable[[int, int, dict], object] | None = None) -> list[dict]:
    """Run every recording of ``inputs`` (see :func:`find_inputs`) on dask; return the rows.

    ``client``: a ``distributed.Client`` to use; else ``scheduler`` (an address such as
    ``tcp://host:8786``) connects to an existing cluster; else a local cluster of ``workers``
    processes (default: the number of CPUs) is started and closed again. ``settings``: see
    :func:`run_one`. ``progress(done, total, row)`` after every recording.
    """
    jobs = inputs if inputs and isinstance(inputs[0], BatchJob) else find_inputs(inputs)
    if not jobs:
        raise InputError("No recordings to run.")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = dict(settings or {})
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - declared dependency
        raise InputError("eht-vp batch needs dask.distributed: pip install distributed.") from exc
    own = []
    if client is None:
        if scheduler:
            client = Client(scheduler)
        else:
            n = int(workers) if workers else max(1, min(len(jobs), os.cpu_count() or 1))
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
            own.append(cluster)
            client = Client(cluster)
        own.insert(0, client)
    rows = []
    try:
        futures = {client.submit(run_one, job, str(out), settings, key=f"eht-vp-{job['name']}-{time.time_ns()}",
                                 pure=False): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - a worker died: report, go on
                row = {"name": job["name"], "file": job.get("video") or job.get("session") or "",
                       "status": "failed", "error": f"worker: {type(exc).__name__}: {exc}"}
            rows.append(row)
            write_summary_csv(out / "summary.csv", rows)
            if progress is not None:
                progress(len(rows), len(jobs), row)
    finally:
        for o in own:
            o.close()
    return rows
