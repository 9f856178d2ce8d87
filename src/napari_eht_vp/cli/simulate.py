"""``eht-vp simulate``: run the spring-network model and write a run folder.

The network comes either from a session file (the VP rest positions after edits and the
pillar points; the same network ``eht-vp fit`` would build from the tracked run) or from a
rectangular ``--rows × --cols`` grid over a ``--length-um × --width-um`` strip. The model
parameters are the session's ``model`` (:meth:`Session.model_params`: the defaults when it has
none, the pillar stiffness from its ``pillars``), updated by ``--params`` (a JSON file with any
:class:`ModelParams` fields, effects included). The output folder has the
same layout as ``eht-vp track`` (tracks.csv, force.csv, summary.json), so simulated and measured
runs can be compared and fitted directly.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.errors import InputError

DEFAULT_FPS = 100.0
DEFAULT_DURATION_S = 1.0
DEFAULT_PIXEL_SIZE_UM = 1.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate the spring-network model, write a run folder",
        description="Simulate the Hill-type 2-D spring network between two pillars and write tracks.csv, "
                    "force.csv and summary.json into --out (the same formats as 'eht-vp track').",
    )
    p.add_argument("--out", required=True, help="output run folder")
    p.add_argument("--session", default=None, help="session JSON: VP positions/pillars (and model) from a tracking session")
    p.add_argument("--rows", type=int, default=None, help="grid rows (without --session)")
    p.add_argument("--cols", type=int, default=None, help="grid columns (without --session)")
    p.add_argument("--length-um", type=float, default=None, dest="length_um", help="strip length, µm (without --session)")
    p.add_argument("--width-um", type=float, default=None, dest="width_um", help="strip width, µm (without --session)")
    p.add_argument("--pillar-gap-um", type=float, default=None, dest="pillar_gap_um",
                   help="distance between the pillar centres, µm (default: length + 2 column spacings)")
    p.add_argument("--params", default=None, help="model parameters JSON (ModelParams fields, incl. 'effects')")
    p.add_argument("--fps", type=float, default=None, help=f"output frame rate, frames/s (default: the session's, else {DEFAULT_FPS})")
    p.add_argument("--duration-s", type=float, default=DEFAULT_DURATION_S, dest="duration_s", help=f"simulated time, s (default {DEFAULT_DURATION_S})")
    p.add_argument("--pixel-size", type=float, default=None, dest="pixel_size",
                   help=f"µm/px of the written tracks (default: the session's, else {DEFAULT_PIXEL_SIZE_UM})")
    p.add_argument("--active-tension", default="twitch", dest="active_tension", metavar="twitch|himces|FILE.csv",
                   help="active-tension source: 'twitch' (the Hill twitch of the parameters), 'himces' (the hiMCES "
                        "hiPSC-CM model's steady beat at the twitch's rate and onset) or a CSV trace with columns "
                        "time_s,tension_kPa (e.g. eht-vp himces's tension.csv); himces and the CSV are scaled to "
                        "the parameters' peak tension (twitch.peak_kPa)")
    p.add_argument("--trace-as-is", action="store_true", dest="trace_as_is",
                   help="use the CSV trace's kPa unscaled instead of scaling it to the peak tension")
    from .himces import add_himces_options

    add_himces_options(p, prefix="himces-")
    p.set_defaults(func=run)


def _read_json(path, what: str) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc}).") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: the {what} is not valid JSON ({exc}).") from exc
    if not isinstance(data, dict):
        raise InputError(f"{path}: the {what} must be a JSON object.")
    return data


def _network_from_session(sess, path: Path, pixel_size_um: float):
    """Network (µm) from a :class:`Session`: its particles (or the grid from roi + grid) and pillar points."""
    from ..core.model import Network

    pil = sess.pillars
    if not pil.left or not pil.right:
        raise InputError(f"{path}: the session has no pillar points ('pillars': {{left, right}}); mark both pillars.",
                         param="pillars")
    left = np.asarray(pil.left, float).reshape(-1, 2).mean(axis=0)
    right = np.asarray(pil.right, float).reshape(-1, 2).mean(axis=0)
    if sess.particles is not None:
        g = sess.particles
        grid_desc = {"source": "session particles", "n": int(g.positions_px.shape[0])}
    elif sess.roi:
        from ..core.particles import make_grid

        g = make_grid(np.asarray(sess.roi, float), (left, right), sess.grid, pixel_size_um=pixel_size_um)
        grid_desc = {"source": "session roi + grid", **sess.grid.to_dict()}
    else:
        raise InputError(f"{path}: the session has neither particles nor an ROI; place the VP grid first.",
                         param="roi")
    net = Network.from_grid(g.positions_px * pixel_size_um, g.row, g.col, pillar_left_um=left * pixel_size_um,
                            pillar_right_um=right * pixel_size_um, node_id=g.track_id)
    return net, grid_desc


def run(args) -> int:
    from ..core.himces.source import tension_source
    from ..core.model import ModelParams, Network, simulate
    from ..core.rundir import make_summary, write_run
    from ..core.session import Session

    sess = None
    if args.session:
        if any(v is not None for v in (args.rows, args.cols, args.length_um, args.width_um)):
            raise InputError("simulate: give either --session or --rows/--cols/--length-um/--width-um, not both.")
        sess = Session.load(args.session)
    elif None in (args.rows, args.cols, args.length_um, args.width_um):
        raise InputError("simulate: give --session S.json, or all of --rows, --cols, --length-um and --width-um.")
    fps = args.fps or (sess.fps if sess else None) or DEFAULT_FPS
    px = args.pixel_size or (sess.pixel_size_um if sess else None) or DEFAULT_PIXEL_SIZE_UM
    fps, px = float(fps), float(px)
    if not (fps > 0 and px > 0 and args.duration_s > 0):
        raise InputError("simulate: --fps, --pixel-size and --duration-s must be > 0.")

    params_file = _read_json(args.params, "parameter file") if args.params else None
    mp = sess.model_params() if sess is not None else ModelParams()
    if params_file:
        mp = ModelParams.from_dict({**mp.to_dict(), **params_file})
    if args.active_tension != "twitch":
        try:
            mp = mp.replace(twitch=tension_source(
                args.active_tension, mp.twitch, mode=args.himces_mode, condition=args.himces_condition,
                severity=args.himces_severity, nai_mM=args.himces_nai_mM, trace_as_is=args.trace_as_is))
        except RuntimeError as exc:  # hiMCES found no beat (e.g. spontaneous under severe ischemia)
            raise InputError(f"simulate: {exc}") from exc

    if sess is not None:
        net, grid_desc = _network_from_session(sess, Path(args.session), px)
    else:
        dx = args.length_um / max(args.cols - 1, 1)
        gap = args.pillar_gap_um if args.pillar_gap_um is not None else args.length_um + 2 * dx
        origin = (2.0 * args.width_um, 0.5 * (gap - args.length_um) + 4.0 * dx)
        net = Network.rectangular(args.rows, args.cols, args.length_um, args.width_um, pillar_gap_um=gap,
                                  origin_yx_um=origin)
        grid_desc = {"source": "rectangular", "rows": args.rows, "cols": args.cols, "length_um": args.length_um,
                     "width_um": args.width_um, "pillar_gap_um": gap}

    n_frames = max(2, int(round(args.duration_s * fps)))
    t = np.arange(n_frames) / fps
    res = simulate(net, mp, t)
    tracks = res.to_tracks(px, fps)
    summary = make_summary(
        "simulate", fps=fps, pixel_size_um=px, axis_yx=net.axis_yx.tolist(), reference_frame=0,
        grid=grid_desc, pillars=res.pillars_px(px),
        pillar_stiffness_uN_per_um=[res.stiffness_left_uN_per_um, res.stiffness_right_uN_per_um],
        model=mp.to_dict(), network=net.summary(), simulation=res.info, n_frames=n_frames,
        metrics={"peak_force_uN": float(np.max(res.force_uN)),
                 "peak_deflection_left_um": float(np.max(res.deflection_left_um)),
                 "peak_deflection_right_um": float(np.max(res.deflection_right_um))},
        session=str(args.session) if args.session else None,
        active_tension=args.active_tension,
    )
    out = write_run(args.out, tracks, res.to_force(), summary)
    print(f"eht-vp simulate: {n_frames} frames of {net.n_nodes} nodes; peak force {np.max(res.force_uN):.4g} µN -> {out}")
    return 0
