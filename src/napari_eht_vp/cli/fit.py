"""``eht-vp fit RUN_DIR --out DIR`` (base model) and ``eht-vp loop RUN_DIR --out DIR`` (closed loop).

RUN_DIR is the output folder of ``eht-vp track`` or ``eht-vp simulate``. Both commands write
``report.json``, ``report.md`` and PNG figures into ``--out``. ``--session S.json`` takes the
options from a session file's ``fit`` / ``diagnose`` entries (:class:`FitOptions`,
:class:`DiagnoseOptions`; e.g. the E prior set in napari's 4. Fit); flags given win over them.
"""

from __future__ import annotations

import argparse
import sys


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="run folder written by 'eht-vp track' or 'eht-vp simulate'")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder for report.json, report.md and figures")
    p.add_argument("--session", default=None, metavar="S.json",
                   help="take the fit (and loop) settings from this session file's 'fit'/'diagnose' entries, "
                        "e.g. one saved by the napari 4. Fit step or RUN_DIR/session.json; a flag given here "
                        "wins over the session (each default below applies when neither sets it)")
    p.add_argument("--max-rows", type=int, default=None, help="subsample the VP grid to at most this many rows (default 8)")
    p.add_argument("--max-cols", type=int, default=None, help="subsample the VP grid to at most this many columns (default 30)")
    p.add_argument("--pillar-attachment", choices=("rim", "centre"), default=None,
                   help="attach the end connectors on the pillar-top rims measured by 'eht-vp track' (default: rim) "
                        "or at the pillar centres")
    p.add_argument("--heldout", default=None,
                   help="'auto' (last beat, or last 25%% of frames with < 2 beats; default), 'none', or a fraction "
                        "of frames")
    p.add_argument("--active-tension", choices=("hill", "himces"), default=None, dest="twitch_source",
                   help="twitch shape: 'hill' (Hill rise/decay fitted, default) or 'himces' (the hiMCES hiPSC-CM "
                        "beat; amplitude, onset, rate and time stretch fitted)")
    p.add_argument("--force-weight", default=None,
                   help="extra weight of the pillar-force block: 'balanced' = as much total weight as all "
                        "displacements together (default), 1 = pure noise weighting, or any positive number")
    p.add_argument("--E-kPa", dest="E_kPa", type=float, default=None, metavar="KPA",
                   help="prior value of the tissue's Young's modulus in kPa (e.g. from tension–strain data); E is held "
                        "there when the data cannot separate it from the active tension (default: 10 kPa, the "
                        "geometric mean of --E-range)")
    p.add_argument("--E-range", dest="E_range", default=None, metavar="MIN,MAX",
                   help="plausible range of E in kPa (default 1,100); a fitted E is confined to it")
    p.add_argument("--no-figures", action="store_true", help="write report.json/report.md only")
    p.add_argument("--quiet", action="store_true", help="no progress messages")


def register(subparsers) -> None:
    pf = subparsers.add_parser(
        "fit", help="fit the base mechanical model to a run folder",
        description="Fit the base model (homogeneous E, global drag, synchronous Hill twitch, linear springs, "
                    "known pillar stiffness) to the VP tracks and pillar force of RUN_DIR.",
    )
    _common(pf)
    pf.set_defaults(func=_run_fit)
    pl = subparsers.add_parser(
        "loop", help="closed loop: fit, diagnose missing effects, refit, report",
        description="Fit the base model, score every candidate effect on the residual, add the best one when it "
                    "significantly improves held-out error and BIC, and repeat until nothing significant remains.",
    )
    _common(pl)
    pl.add_argument("--effects", default=None,
                    help="comma-separated candidate effects (default: all effects of the library)")
    pl.add_argument("--max-effects", type=int, default=None, help="stop after adding this many effects (default 3)")
    pl.add_argument("--bic-threshold", type=float, default=None, help="ΔBIC needed to accept an effect (default 10)")
    pl.add_argument("--min-heldout-gain", type=float, default=None,
                    help="relative reduction of the held-out residual (noise-weighted displacements + force) needed to accept an effect (default 0.10)")
    pl.set_defaults(func=_run_loop)


def _session(args):
    """The session of ``--session`` (None without it)."""
    from ..core.session import Session

    return Session.load(args.session) if args.session else None


def _options(args, session=None):
    """:class:`FitOptions`: the session's ``fit`` (else the defaults) with the flags given applied."""
    from ..core.errors import InputError
    from ..core.fit.options import FitOptions

    given = {name: getattr(args, name) for name in ("max_rows", "max_cols", "heldout", "force_weight",
                                                     "twitch_source", "E_kPa")
             if getattr(args, name) is not None}
    if args.pillar_attachment is not None:
        given["pillar_rim"] = args.pillar_attachment == "rim"
    if args.E_range is not None:
        try:
            given["E_min_kPa"], given["E_max_kPa"] = (float(v) for v in str(args.E_range).split(","))
        except ValueError:
            raise InputError(f"--E-range must be two numbers MIN,MAX in kPa (e.g. 1,100), got {args.E_range!r}.") from None
    base = session.fit_options() if session is not None else FitOptions()
    return base.replace(**given)


def _diagnose_options(args, session=None):
    """:class:`DiagnoseOptions`: the session's ``diagnose`` (else the defaults) with the flags given applied."""
    from ..core.errors import InputError
    from ..core.fit.options import DiagnoseOptions

    given = {name: getattr(args, name) for name in ("max_effects", "bic_threshold", "min_heldout_gain")
             if getattr(args, name) is not None}
    base = session.diagnose_options() if session is not None else DiagnoseOptions()
    dopt = base.replace(**given)
    if dopt.max_effects < 1:
        where = "--max-effects" if "max_effects" in given else "the session's diagnose.max_effects"
        raise InputError(f"{where} must be at least 1, got {dopt.max_effects} (for the base model alone use "
                         "'eht-vp fit').", param=dopt.param_of("max_effects"))
    return dopt


def _base_summary(fit) -> list[str]:
    """Lines on how the base fit was made: start won, E, drag, force, zero-motion RMS."""
    info = fit.info or {}
    v = fit.values
    zm = info.get("zero_motion") or {}
    out = [f"start won: {info.get('start_won')}"]
    e = f"E = {v['E_kPa']:.3g} kPa " + ("(held at the prior)" if "E_kPa" in fit.held else
                                       f"(fitted, ± {fit.sigma.get('E_kPa', float('nan')):.2g})")
    out.append(f"{e}; drag γ = {v['gamma_uN_s_per_um']:.3g} µN·s/µm (relaxation τ ≈ {info.get('relaxation_time_s', float('nan')):.3g} s)")
    if fit.force_rms_train_uN is not None:
        out.append(f"force RMS {fit.force_rms_train_uN:.3g} µN (predicting no motion: {zm.get('force_rms_train_uN') or float('nan'):.3g} µN)")
    if zm.get("rms_train_um") is not None:
        out.append(f"predicting no motion: RMS {zm['rms_train_um']:.4g} µm (fitted frames), "
                   f"{zm.get('rms_heldout_um') or float('nan'):.4g} µm (held out)")
    return out


def _read(args):
    """The run folder, after checking that --out can be written and that the run holds motion
    above its noise (before any fitting)."""
    from ..core.checks import require_motion
    from ..core.outdir import check_output_folder
    from ..core.rundir import read_run

    check_output_folder(args.out)
    run = read_run(args.run_dir)
    require_motion(run)  # motion within the noise: nothing to fit
    return run


def _recorded(args, opts) -> dict:
    return {**opts.to_dict(), "figures": not args.no_figures, "command": args.command, "session": args.session}


def _say(args):
    if args.quiet:
        return None
    return lambda msg: print(f"eht-vp {args.command}: {msg}", file=sys.stderr)


def _run_fit(args) -> int:
    from ..core.fit import fit_base
    from ..core.fit.report import write_report

    opts = _options(args, _session(args))
    run = _read(args)
    say = _say(args)
    if say:
        say("fitting the base model")
    fit = fit_base(run, opts)
    path = write_report(fit, args.out, figures=not args.no_figures, run_dir=args.run_dir,
                        options=_recorded(args, opts))
    print(f"base fit: RMS {fit.rms_train_um:.4g} µm (fitted frames), {fit.rms_heldout_um:.4g} µm (held out)")
    for line in _base_summary(fit):
        print(f"  {line}")
    for n in fit.notes:
        print(f"  {n}")
    print(f"report: {path}")
    return 0


def _run_loop(args) -> int:
    from ..core.errors import InputError
    from ..core.fit import run_loop
    from ..core.fit.library import FIT_EFFECTS
    from ..core.fit.report import write_report

    cands = None
    if args.effects:
        cands = [e.strip() for e in args.effects.split(",") if e.strip()]
        bad = [e for e in cands if e not in FIT_EFFECTS]
        if bad:
            raise InputError(f"--effects: unknown effect(s) {bad}; known: {sorted(FIT_EFFECTS)}.")
        if not cands:
            raise InputError("--effects: name at least one effect (or leave the flag out for all).")
    session = _session(args)
    opts = _options(args, session)
    dopt = _diagnose_options(args, session)
    run = _read(args)
    rep = run_loop(run, opts, diagnose_options=dopt, candidates=cands, progress=_say(args))
    path = write_report(rep, args.out, figures=not args.no_figures, run_dir=args.run_dir,
                        options=_recorded(args, opts))
    print(f"verdict: {rep.verdict}")
    print(f"base fit: RMS {rep.rms_before_um:.4g} µm (fitted frames)")
    for line in _base_summary(rep.base_fit):
        print(f"  {line}")
    print(f"RMS {rep.rms_before_um:.4g} → {rep.rms_after_um:.4g} µm (fitted frames), "
          f"{rep.heldout_rms_before_um:.4g} → {rep.heldout_rms_after_um:.4g} µm (held out)")
    print(f"report: {path}")
    return 0
