"""Residual analysis and the report (``report.json``, ``report.md``, PNG figures).

Residual r(node, t) = measured − simulated displacement (µm, (y, x)), also split into the
components parallel (∥) and perpendicular (⊥) to the tissue axis. Summaries: RMS over all
frames / training frames / held-out frames (µm and % of the peak displacement), per node (a
map), per grid row and column, per frame, and the dominant spatio-temporal patterns (SVD of
the (T, 2N) residual matrix), each described in words by its closest template (uniform
translation, uniform axial strain, transverse gradient, …).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..outdir import staged_folder
from ..rundir import write_json
from ..atomic import atomic_path, atomic_write_text
from .optimiser import FitResult
from .library import FIT_EFFECTS
from .problem import FitProblem, Prediction


# ----------------------------------------------------------------------------------------------
# residual analysis


def _templates(problem: FitProblem) -> dict[str, np.ndarray]:
    """Unit (N, 2) spatial templates, in (y, x) components."""
    m = problem.measured
    a, p = m.axis_yx, m.perp_yx
    ax = m.rest_um @ a
    tr = m.rest_um @ p
    xi = (ax - ax.mean()) / (np.ptp(ax) / 2 if np.ptp(ax) > 0 else 1.0)
    et = (tr - tr.mean()) / (np.ptp(tr) / 2 if np.ptp(tr) > 0 else 1.0)
    one = np.ones(m.n_nodes)
    out = {
        "uniform translation along the axis": one[:, None] * a,
        "uniform translation across the axis": one[:, None] * p,
        "uniform axial strain (ends moving in or out together)": xi[:, None] * a,
        "axial motion varying across the width (top vs bottom rows)": et[:, None] * a,
        "transverse motion varying along the axis (bending/rotation)": xi[:, None] * p,
        "transverse strain (width changing)": et[:, None] * p,
        "left–right asymmetric axial motion": (xi**2 - np.mean(xi**2))[:, None] * a,
    }
    for k, v in out.items():
        n = np.linalg.norm(v)
        out[k] = v / n if n > 0 else v
    return out


def describe_pattern(problem: FitProblem, spatial: np.ndarray) -> tuple[str, float]:
    """Closest template of an (N, 2) spatial pattern and |cosine| similarity."""
    best, best_c = "irregular pattern", 0.0
    v = spatial / (np.linalg.norm(spatial) or 1.0)
    for name, t in _templates(problem).items():
        c = abs(float(np.sum(v * t)))
        if c > best_c:
            best, best_c = name, c
    if best_c < 0.4:
        return "irregular pattern (no simple template)", best_c
    if best_c < 0.7:
        return f"mixed pattern (closest template: {best})", best_c
    return best, best_c


def residual_analysis(problem: FitProblem, pred: Prediction, n_patterns: int = 3) -> dict:
    """Summaries of the displacement (and force) residual of a prediction (see module docstring)."""
    m = problem.measured
    r = problem.residual_um(pred)  # (T, N, 2)
    par = r @ m.axis_yx
    perp = r @ m.perp_yx
    mag2 = np.sum(r**2, axis=-1)  # (T, N)
    peak = max(m.peak_disp_um(), 1e-12)

    def rms(mask=None):
        x = mag2 if mask is None else mag2[mask]
        return float(np.sqrt(np.mean(x))) if x.size else None

    per_node = np.sqrt(mag2.mean(axis=0))
    rows, cols = np.unique(m.row), np.unique(m.col)
    per_row = [float(np.sqrt(mag2[:, m.row == i].mean())) for i in rows]
    per_col = [float(np.sqrt(mag2[:, m.col == j].mean())) for j in cols]
    per_frame = np.sqrt(mag2.mean(axis=1))
    M = r.reshape(r.shape[0], -1)
    U, s, Vt = np.linalg.svd(M, full_matrices=False)
    energy = s**2 / max(float(np.sum(s**2)), 1e-300)
    patterns = []
    for k in range(min(n_patterns, s.size)):
        spatial = Vt[k].reshape(m.n_nodes, 2)
        words, sim = describe_pattern(problem, spatial)
        patterns.append({
            "rank": k + 1, "energy_fraction": float(energy[k]), "singular_value_um": float(s[k]),
            "description": words, "template_similarity": round(sim, 3),
            "temporal_um": (U[:, k] * s[k]).round(5).tolist(), "spatial": spatial.round(5).tolist(),
        })
    out = {
        "rms_um": rms(), "rms_train_um": rms(problem.train),
        "rms_heldout_um": rms(problem.heldout) if problem.heldout.any() else None,
        "rms_percent_of_peak": 100.0 * rms() / peak, "peak_displacement_um": peak,
        "rms_parallel_um": float(np.sqrt(np.mean(par**2))), "rms_perpendicular_um": float(np.sqrt(np.mean(perp**2))),
        "per_node_rms_um": per_node.round(5).tolist(), "per_row_rms_um": per_row, "per_col_rms_um": per_col,
        "rows": rows.tolist(), "cols": cols.tolist(), "per_frame_rms_um": per_frame.round(5).tolist(),
        "patterns": patterns,
        "noise_floor_um": float(problem.noise.sigma_disp_um * math.sqrt(2)),
    }
    fr = problem.force_rms_uN(pred, np.ones(m.n_frames, bool))
    out["force_rms_uN"] = fr
    if m.force_uN is not None:
        out["peak_force_uN"] = float(np.max(np.abs(m.force_uN)))
    return out


# ----------------------------------------------------------------------------------------------
# report assembly


def _safe(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _clean(o):
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, float)):
        return _safe(float(o))
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    return o


def report_dict(obj, *, run_dir=None, options: dict | None = None) -> dict:
    """JSON content of a report for a :class:`~.loop.LoopReport` or a :class:`FitResult`.

    ``run_dir`` (the run folder fitted) and ``options`` (the options used) are recorded as
    ``run`` and ``options``; they default to what a LoopReport carries."""
    from .loop import LoopReport

    given_options = options
    if isinstance(obj, LoopReport):
        problem, base, final = obj.problem, obj.base_fit, obj.final_fit
        kind, steps, added, verdict = "loop", [s.to_dict() for s in obj.steps], list(obj.effects_added), obj.verdict
        nd, elapsed, run_path = obj.not_distinguishable, obj.elapsed_s, obj.run_path
        options = obj.options
    elif isinstance(obj, FitResult):
        problem = getattr(obj, "problem", None)
        if problem is None:
            raise TypeError("write_report: a FitResult needs its .problem (use fit_base, which attaches it).")
        base = final = obj
        kind, steps, added, nd, elapsed = "fit", [], [], [], obj.elapsed_s
        verdict = "base model fitted (no effect diagnosis: run 'eht-vp loop' for that)"
        run_path, options = None, {}
    else:
        raise TypeError(f"write_report: expected a LoopReport or FitResult, got {type(obj).__name__}.")
    if run_dir is not None:
        run_path = str(Path(run_dir).resolve())
    if given_options is not None:
        options = {**given_options, **options}
    before = residual_analysis(problem, base.prediction)
    after = residual_analysis(problem, final.prediction)
    m = problem.measured
    out = {
        "kind": kind, "run": run_path,
        "rms_before_um": base.rms_train_um, "rms_after_um": final.rms_train_um,
        "heldout_rms_before_um": _safe(base.rms_heldout_um), "heldout_rms_after_um": _safe(final.rms_heldout_um),
        "rms_before_percent_of_peak": 100 * base.rms_train_um / max(m.peak_disp_um(), 1e-12),
        "rms_after_percent_of_peak": 100 * final.rms_train_um / max(m.peak_disp_um(), 1e-12),
        "force_rms_before_uN": base.force_rms_train_uN, "force_rms_after_uN": final.force_rms_train_uN,
        "effects_added": added, "verdict": verdict, "not_distinguishable": nd, "steps": steps,
        "absorbed_misfit": list(getattr(obj, "absorbed", []) or []),
        "zero_motion": problem.zero_motion(), "base_fit_info": base.info,
        "base_fit": base.to_dict(), "final_fit": final.to_dict(),
        "data": {
            "n_frames": m.n_frames, "n_nodes": m.n_nodes, "fps": m.fps,
            "rows": int(np.unique(m.row).size), "cols": int(np.unique(m.col).size),
            "pillar_stiffness_uN_per_um": list(m.stiffness_uN_per_um) if m.stiffness_uN_per_um else None,
            "has_deflection": m.deflection_um is not None,
            "beats": problem.beats.to_dict() if problem.beats is not None else None,
            "split": problem.split_text, "n_train_frames": int(problem.train.sum()),
            "n_heldout_frames": int(problem.heldout.sum()),
        },
        "noise": problem.noise.to_dict(),
        "residual_before": before, "residual_after": after,
        "model_calls": problem.n_calls, "elapsed_s": elapsed, "options": options,
        "active_tension": _active_tension(problem),
    }
    return _clean(out)


def _active_tension(problem) -> dict:
    """Which twitch shape the fit used (the Hill twitch, or the hiMCES beat with its settings)."""
    model = problem.model
    if getattr(model, "twitch_source", "hill") == "himces":
        tw = model.template.twitch
        return {"source": "himces", "settings": tw.settings().to_dict(),
                "text": f"hiMCES beat ({tw.mode}, {tw.condition}; amplitude, onset, rate and time stretch fitted)"}
    return {"source": "hill", "text": "Hill twitch (rise and decay fitted)"}


def write_report(obj, out_dir, *, figures: bool = True, run_dir=None, options: dict | None = None) -> Path:
    """Write ``report.json``, ``report.md`` and PNG figures into ``out_dir`` (atomically).

    ``obj``: a :class:`~.loop.LoopReport` (``run_loop``) or a :class:`FitResult` (``fit_base``).
    ``run_dir``, ``options``: recorded in ``report.json`` (see :func:`report_dict`).
    Returns the path of ``report.json``.
    """
    d = report_dict(obj, run_dir=run_dir, options=options)
    with staged_folder(out_dir, "report") as st:  # whole or not at all (core/outdir.py)
        d["run_id"] = st.run_id
        figs = write_figures(obj, st.path) if figures else []
        d["figures"] = [f.name for f in figs]
        write_json(st.path / "report.json", d)
        atomic_write_text(st.path / "report.md", markdown(d))
    return Path(out_dir) / "report.json"


# ----------------------------------------------------------------------------------------------
# figures


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    return path


def _E_cell(fit: dict) -> str:
    """E of a fit's dict for the summary table: '86.1 ± 12 (fitted)' or '86.1, held: why'."""
    p = next((q for q in fit.get("parameters") or [] if q.get("name") == "E_kPa"), None)
    if p is None or p.get("value") is None:
        return ""
    why = (fit.get("held") or {}).get("E_kPa")
    if why:
        return f"{_fmt(p['value'], 3)} — **not determined, held**: {why}"
    return f"{_fmt(p['value'], 3)} ± {_fmt(p.get('sigma'), 2)} (fitted)"


def write_figures(obj, out: Path) -> list[Path]:
    """Residual maps (before/after), measured vs simulated traces, residual patterns."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .loop import LoopReport

    if isinstance(obj, LoopReport):
        problem, base, final = obj.problem, obj.base_fit, obj.final_fit
    else:
        problem, base, final = obj.problem, obj, obj
    m = problem.measured
    paths = []
    t = m.time_s
    rb = np.sqrt(np.sum(problem.residual_um(base.prediction) ** 2, axis=-1).mean(axis=0))
    ra = np.sqrt(np.sum(problem.residual_um(final.prediction) ** 2, axis=-1).mean(axis=0))
    vmax = float(max(rb.max(), ra.max(), 1e-12))

    # 1. residual maps
    # size the panels to the tissue's aspect ratio (equal axes): a fixed figure left half of it empty
    span = np.ptp(m.rest_um, axis=0) + 2.0 * max(float(np.ptp(m.rest_um, axis=0).max()) * 0.03, 1.0)
    aspect = float(span[1] / max(span[0], 1e-9))
    panel_h = float(np.clip(6.2 / aspect, 1.0, 3.4))
    fig, axes = plt.subplots(2, 1, figsize=(min(panel_h * aspect, 6.2) + 1.8, 2 * panel_h + 0.9),
                             constrained_layout=True)
    for ax, val, title in ((axes[0], rb, "base model"), (axes[1], ra, "final model")):
        sc = ax.scatter(m.rest_um[:, 1], m.rest_um[:, 0], c=val, cmap="magma", vmin=0, vmax=vmax, s=60)
        ax.set_title(f"RMS residual per node, {title} (overall {np.sqrt(np.mean(val**2)):.3g} µm)", fontsize=9)
        ax.set_aspect("equal")
        ax.invert_yaxis()
        ax.set_xlabel("x (µm)", fontsize=8)
        ax.set_ylabel("y (µm)", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.colorbar(sc, ax=axes, label="µm", shrink=0.8)
    paths.append(_save(fig, out / "residual_maps.png"))
    plt.close(fig)

    # 2. traces
    ax_c = m.rest_um @ m.axis_yx
    mid_row = np.unique(m.row)[len(np.unique(m.row)) // 2]
    sel = np.flatnonzero(m.row == mid_row) if (m.row == mid_row).any() else np.arange(m.n_nodes)
    sel = sel[np.argsort(ax_c[sel])]
    nodes = [sel[0], sel[len(sel) // 2], sel[-1]]
    n_panels = len(nodes) + (1 if m.deflection_um is not None else 0)
    fig, axes = plt.subplots(n_panels, 1, figsize=(8, 1.6 * n_panels + 0.6), sharex=True, constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, i in zip(axes, nodes):
        ax.plot(t, m.disp_um[:, i] @ m.axis_yx, "k.", ms=2, label="measured")
        ax.plot(t, base.prediction.disp_um[:, i] @ m.axis_yx, "C0-", lw=1, label="base model")
        if final is not base:
            ax.plot(t, final.prediction.disp_um[:, i] @ m.axis_yx, "C3-", lw=1, label="final model")
        ax.set_ylabel(f"node {i}\n∥ disp. (µm)", fontsize=8)
        ax.tick_params(labelsize=7)
    if m.deflection_um is not None:
        ax = axes[-1]
        k = np.asarray(m.stiffness_uN_per_um) if m.stiffness_uN_per_um else np.ones(2)
        unit = "µN" if m.stiffness_uN_per_um else "µm (defl.)"
        meas = 0.5 * (m.deflection_um * k).sum(axis=1)
        ax.plot(t, meas, "k.", ms=2, label="measured")
        ax.plot(t, 0.5 * (base.prediction.deflection_um * k).sum(axis=1), "C0-", lw=1, label="base model")
        if final is not base:
            ax.plot(t, 0.5 * (final.prediction.deflection_um * k).sum(axis=1), "C3-", lw=1, label="final model")
        ax.set_ylabel(f"force\n({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes:
        if problem.heldout.any():
            ax.axvspan(t[problem.heldout][0], t[-1], color="0.9", zorder=-1)
    axes[0].legend(fontsize=7, loc="upper right", ncols=3)
    axes[0].set_title("measured vs simulated (grey band: held-out frames)", fontsize=9)
    axes[-1].set_xlabel("time (s)", fontsize=8)
    paths.append(_save(fig, out / "traces.png"))
    plt.close(fig)

    # 3. dominant residual patterns of the base model
    r = problem.residual_um(base.prediction).reshape(m.n_frames, -1)
    U, s, Vt = np.linalg.svd(r, full_matrices=False)
    k = min(2, s.size)
    fig, axes = plt.subplots(k, 2, figsize=(9, 2.3 * k + 0.4), constrained_layout=True, squeeze=False)
    en = s**2 / max(float(np.sum(s**2)), 1e-300)
    for j in range(k):
        sp = Vt[j].reshape(m.n_nodes, 2)
        words, _ = describe_pattern(problem, sp)
        axes[j, 0].plot(t, U[:, j] * s[j], "C2-", lw=1)
        axes[j, 0].set_ylabel(f"mode {j + 1}\n({100 * en[j]:.0f} %)", fontsize=8)
        axes[j, 0].tick_params(labelsize=7)
        axes[j, 1].quiver(m.rest_um[:, 1], m.rest_um[:, 0], sp[:, 1], -sp[:, 0], color="C2")
        axes[j, 1].scatter(m.rest_um[:, 1], m.rest_um[:, 0], s=4, c="k")
        axes[j, 1].invert_yaxis()
        axes[j, 1].set_aspect("equal")
        axes[j, 1].set_title(words, fontsize=8)
        axes[j, 1].tick_params(labelsize=7)
    axes[-1, 0].set_xlabel("time (s)", fontsize=8)
    axes[0, 0].set_title("dominant residual patterns of the base model (SVD)", fontsize=9)
    paths.append(_save(fig, out / "residual_patterns.png"))
    plt.close(fig)
    return paths


# ----------------------------------------------------------------------------------------------
# markdown


def _fmt(x, nd=4):
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:.{nd}g}"
    return str(x)


def markdown(d: dict) -> str:
    """Readable report from the JSON content."""
    L = []
    L.append("# Closed-loop model fit" if d["kind"] == "loop" else "# Base-model fit")
    if d.get("run"):
        L.append(f"\nRun folder: `{d['run']}`")
    L.append(f"\n**Verdict:** {d['verdict']}\n")
    data = d["data"]
    L.append(f"Data: {data['n_nodes']} virtual particles ({data['rows']} rows × {data['cols']} columns), "
             f"{data['n_frames']} frames at {data['fps']:.4g} fps; "
             + (f"pillar stiffness {', '.join(f'{k:.4g}' for k in data['pillar_stiffness_uN_per_um'])} µN/µm"
                if data["pillar_stiffness_uN_per_um"] else "no calibrated pillar stiffness")
             + f". {data['split'].capitalize()}.")
    if d.get("active_tension"):
        L.append(f"Active tension: {d['active_tension']['text']}.")
    nz = d["noise"]
    L.append(f"Noise: σ = {nz['sigma_disp_um']:.3g} µm per displacement component"
             + (f", σ = {nz['sigma_defl_um']:.3g} µm per pillar deflection" if nz.get("sigma_defl_um") else "")
             + f" ({nz['method']}; lag-1 correlation {nz['rho']:.2f})"
             + (f"; the model's own error of the deflections (grid refined once) {100 * nz['deflection_rel_error']:.2g} % "
                "of them, part of the force evidence's noise" if nz.get("deflection_rel_error") else "") + ".\n")
    L.append("| | base model | final model |\n|---|---|---|")
    L.append(f"| RMS displacement residual, fitted frames (µm) | {_fmt(d['rms_before_um'])} | {_fmt(d['rms_after_um'])} |")
    L.append(f"| … % of peak displacement | {_fmt(d['rms_before_percent_of_peak'], 3)} | {_fmt(d['rms_after_percent_of_peak'], 3)} |")
    L.append(f"| RMS residual, held-out frames (µm) | {_fmt(d['heldout_rms_before_um'])} | {_fmt(d['heldout_rms_after_um'])} |")
    if d.get("force_rms_before_uN") is not None:
        L.append(f"| RMS force residual, fitted frames (µN) | {_fmt(d['force_rms_before_uN'])} | {_fmt(d['force_rms_after_uN'])} |")
    bf, ff = d.get("base_fit") or {}, d.get("final_fit") or {}
    if bf.get("force_rms_heldout_uN") is not None and ff.get("force_rms_heldout_uN") is not None:
        L.append(f"| RMS force residual, held-out frames (µN) | {_fmt(bf['force_rms_heldout_uN'])} | "
                 f"{_fmt(ff['force_rms_heldout_uN'])} |")
    if _E_cell(bf) or _E_cell(ff):
        L.append(f"| tissue stiffness E (kPa) | {_E_cell(bf)} | {_E_cell(ff)} |")
    zm = d.get("zero_motion") or {}
    if zm.get("rms_train_um") is not None:
        L.append(f"| predicting no motion at all (µm, fitted / held out) | {_fmt(zm['rms_train_um'])} / "
                 f"{_fmt(zm.get('rms_heldout_um'))} | |")
    L.append(f"\nNoise floor of the vector residual: ≈ {d['residual_after']['noise_floor_um']:.3g} µm.\n")
    info = d.get("base_fit_info") or {}
    if info.get("starts"):
        L.append("## Base fit\n")
        L.append("| start | γ start (µN·s/µm) | τ start (s) | χ² after the first iterations | RMS (µm) | |\n|---|---|---|---|---|---|")
        for r in info["starts"]:
            L.append(f"| {r['start']} | {_fmt(r['gamma_start_uN_s_per_um'], 3)} | {_fmt(r['relaxation_time_start_s'], 3)} | "
                     f"{_fmt(r.get('chi2'), 5)} | {_fmt(r.get('rms_train_um'))} | {'**won**' if r.get('won') else ''} |")
        sep = info.get("E_separability") or {}
        E = d["base_fit"]["values"].get("E_kPa")
        L.append(f"\nStart won: **{info.get('start_won')}**. Relaxation time of the fit τ ≈ {_fmt(info.get('relaxation_time_s'), 3)} s "
                 f"(twitch half-rise {_fmt(info.get('rise_s'), 3)} s). E prior {_fmt(info.get('E_prior_kPa'), 3)} kPa "
                 f"({'given' if info.get('E_prior_given') else 'default'}; plausible range {info.get('E_range_kPa')} kPa): "
                 + (f"E **held** at the prior ({d['base_fit']['held'].get('E_kPa', '')})" if info.get("E_held")
                    else f"E fitted, {_fmt(E, 3)} kPa")
                 + (f"; separability R = {sep['multiple_correlation']:.4f}" if sep.get("multiple_correlation") is not None else "")
                 + ".\n")
    L.append("## Final parameters\n")
    L.append("| parameter | value | ± 1 σ | unit | meaning |\n|---|---|---|---|---|")
    for p in d["final_fit"]["parameters"]:
        L.append(f"| {p['name']} | {_fmt(p['value'])} | {_fmt(p['sigma'], 2)} | {p['unit']} | {p['doc']} |")
    if d["final_fit"]["identifiability"]:
        L.append("\n**Identifiability:**\n")
        for n in d["final_fit"]["identifiability"]:
            L.append(f"- {n}")
    for step in d["steps"]:
        L.append(f"\n## Diagnosis step {step['iteration']}"
                 + (f" (model so far: {', '.join(step['effects_before'])})" if step["effects_before"] else " (base model)"))
        L.append("\n| candidate | score χ² | dof | log10 p | explains of ‖r‖² | signature left after projection | |\n|---|---|---|---|---|---|---|")
        for s in step["candidate_scores"]:
            lp = "< −300" if s["log10_p"] <= -300 else f"{s['log10_p']:.1f}"
            L.append(f"| {s['effect']} | {s['statistic']:.4g} | {s['dof']} | {lp} | "
                     f"{100 * s['fraction_explained']:.2f} % | {100 * s['signature_remaining_after_projection']:.1f} % | "
                     f"{s['note']} |")
        if step["refits"]:
            L.append("\n| refit with | RMS fitted (µm) | RMS held out (µm) | ΔBIC | decision |\n|---|---|---|---|---|")
            for r in step["refits"]:
                L.append(f"| {r['effect']} | {_fmt(r['rms_train_um'])} | {_fmt(r['rms_heldout_um'])} | "
                         f"{r['delta_bic']:.1f} | {r['reason']} |")
            for r in step["refits"]:
                for name, text in (r.get("evidence") or {}).items():
                    L.append(f"\n- independent evidence on {name} ({r['effect']} refit): {text}.")
        L.append(f"\nChosen: **{step['chosen'] or 'none'}**.")
    if d.get("absorbed_misfit"):
        L.append("\n## Misfit absorbed at a bound (not found)\n")
        for a in d["absorbed_misfit"]:
            L.append(f"- {a['effect']}: {a['parameter']} = {a['value']:.4g} ended at the bound {a['bound']:.4g} of its range "
                     f"(widened once) — absorbs {_fmt(a.get('absorbed_um'), 3)} µm RMS of misfit; not reported as an effect.")
    if d["not_distinguishable"]:
        L.append("\n## Not distinguishable with these data\n")
        for e in d["not_distinguishable"]:
            L.append(f"- {e['effect']}: {e['note']}.")
    L.append("\n## Residual of the base model\n")
    rb = d["residual_before"]
    L.append(f"∥ {rb['rms_parallel_um']:.3g} µm, ⊥ {rb['rms_perpendicular_um']:.3g} µm RMS. "
             "Per row (µm): " + ", ".join(f"{x:.3g}" for x in rb["per_row_rms_um"])
             + "; per column (µm): " + ", ".join(f"{x:.3g}" for x in rb["per_col_rms_um"]) + ".\n")
    for p in rb["patterns"]:
        L.append(f"- pattern {p['rank']}: {100 * p['energy_fraction']:.1f} % of the residual energy — {p['description']}"
                 f" (similarity {p['template_similarity']:.2f})")
    if d.get("figures"):
        L.append("\n## Figures\n")
        for f in d["figures"]:
            L.append(f"![{f}]({f})\n")
    L.append("\n## Effects the loop can test\n")
    for name, e in FIT_EFFECTS.items():
        L.append(f"- **{name}**: {e.meaning}")
    L.append(f"\n_{d['model_calls']} model runs, {d['elapsed_s']:.1f} s._\n")
    return "\n".join(L) + "\n"


def load_report(path) -> dict:
    """Read a ``report.json``."""
    return json.loads(Path(path).read_text())
