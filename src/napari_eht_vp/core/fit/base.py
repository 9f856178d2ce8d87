"""The base fit: the problem of a run folder and the fit of the base model.

:func:`build_problem` turns a run folder into a :class:`~.problem.FitProblem` (network from
the tracks, noise, split, independent evidence); :func:`fit_base` fits the base model
(homogeneous E, global drag γ, synchronous periodic Hill twitch, linear springs, known pillar
stiffness) to a run folder or a ready problem.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..rundir import RunData
from .forward import NetworkModel
from .optimiser import FitResult, covariance, least_squares_fit, row_scale_of
from .options import FitOptions
from .problem import FitProblem, FreeParam, Measured, base_free_params
from .starts import relaxation_time_s, start_points

__all__ = ["build_problem", "fit_base", "run_evidence", "deflection_evidence", "deflection_ratio", "base_params_for", "E_separability"]


def build_problem(run: RunData, options: FitOptions | None = None, *, model=None) -> FitProblem:
    """The least-squares problem of a run folder (network from the tracks, noise, split).

    ``model``: a forward model to use instead of the network model (tests, custom models).
    The run's ground truth (``summary["truth"]``, ``summary["model"]``) is never read.
    """
    opt = options or FitOptions()
    m, idx = Measured.from_run(run, opt.max_rows, opt.max_cols)
    if model is None:
        from ..model import Network  # noqa: PLC0415
        from ..model.network import run_pillars  # noqa: PLC0415

        pillars, edge = run_pillars(run, opt.pillar_rim)
        sub = run.tracks.subset(idx)
        # subsampled grids keep every k-th row/column: renumber them 0, 1, 2, … so that the
        # network connects neighbouring kept rows/columns (holes would mean missing elements)
        sub.row = np.searchsorted(np.unique(sub.row), sub.row)
        sub.col = np.searchsorted(np.unique(sub.col), sub.col)
        network = Network.from_tracks(sub, pillars, pillar_radius_px=edge)
        twitch = None
        if opt.twitch_source == "himces":
            from ..himces import HimcesTwitch  # noqa: PLC0415

            twitch = HimcesTwitch()
            twitch.cycle()  # compute (or read) the cached limit cycle once, before the fit
        model = NetworkModel(network, m.time_s, m.reference_frame, twitch=twitch)
    problem = FitProblem.from_measured(m, model, opt.heldout, opt.force_weight)
    problem.evidence.update(run_evidence(run))
    problem.evidence.update(deflection_evidence(problem))
    return problem


def run_evidence(run: RunData) -> dict:
    """Independent measurements in a run folder that effects are checked against
    (:attr:`FitProblem.evidence`): the static background's drift velocity, when measured."""
    bg = (run.summary or {}).get("background") or {}
    out = {}
    if bg.get("velocity_um_s") is not None and int(bg.get("n_points") or 0) > 0:
        out["background_velocity_um_s"] = [float(v) for v in bg["velocity_um_s"]]
        out["background_velocity_sigma_um_s"] = [float(v) for v in bg.get("velocity_sigma_um_s") or (0.0, 0.0)]
        sys_ = bg.get("velocity_sigma_sys_um_s")
        if sys_ is not None:
            out["background_velocity_sigma_sys_um_s"] = [float("nan") if v is None else float(v) for v in sys_]
        out["background_n_points"] = int(bg["n_points"])
        # run folders written before the all-pixel measurement have no flag: ≥ 3 patches was the old rule
        out["background_reliable"] = bool(bg.get("reliable", int(bg["n_points"]) >= 3))
    return out


def deflection_ratio(deflection_um: np.ndarray) -> tuple[float, np.ndarray]:
    """Amplitude ratio δ_L/δ_R (RMS over the active frames, where the mean deflection exceeds
    20 % of its peak; insensitive to a phase lag between the pillars) and the active-frame mask."""
    d = np.asarray(deflection_um, float)
    mean = d.mean(axis=1)
    act = mean > 0.2 * float(np.max(mean)) if np.max(mean) > 0 else np.zeros(mean.size, bool)
    if act.sum() < 3:
        return float("nan"), act
    den = float(np.sum(d[act, 1] ** 2))
    return (float(np.sqrt(np.sum(d[act, 0] ** 2) / den)) if den > 0 else float("nan")), act


def deflection_evidence(problem: FitProblem) -> dict:
    """The measured pillar deflection ratio δ_L/δ_R (:func:`deflection_ratio`) with its
    statistical error in ln(ratio) (the deflection noise propagated, inflated for correlated
    noise), and whether both pillars deflect ≥ 20 σ at peak. A refit's model ratio is compared
    with it (``pillar_asymmetry``'s ``compare``)."""
    m = problem.measured
    if m.deflection_um is None:
        return {}
    r, act = deflection_ratio(m.deflection_um)
    if not (np.isfinite(r) and r > 0):
        return {}
    dl, dr = m.deflection_um[act, 0], m.deflection_um[act, 1]
    sd = float(problem.noise.sigma_defl_um or 0.0)
    # ln r = ½(ln Σδ_L² − ln Σδ_R²): σ² ≈ σ_δ²·(1/Σδ_L² + 1/Σδ_R²)·κ
    s_ln = sd * np.sqrt(problem.noise.inflation * (1.0 / max(float(dl @ dl), 1e-300) + 1.0 / max(float(dr @ dr), 1e-300)))
    return {"deflection_ratio": r, "deflection_ratio_sigma_ln": float(s_ln),
            "deflection_snr_ok": bool(sd > 0 and min(np.max(dl), np.max(dr)) >= 20.0 * sd)}


def base_params_for(problem: FitProblem, start: dict, options: FitOptions | None = None, *,
                    fit_E: bool | None = None, gamma_ref: float | None = None) -> list[FreeParam]:
    """Free base parameters of ``problem`` around ``start``.

    E is free (within the options' plausible range) only with a calibrated pillar stiffness
    (``fit_E`` None) or when ``fit_E`` says so; the pillar stiffness is free without one. The beat
    rate is fitted only when the training frames hold ≥ 2 beats (otherwise it stays at the rate
    measured from the beat timing: the fit could not constrain it).
    """
    opt = options or FitOptions()
    k_known = "pillar_k_uN_per_um" in problem.fixed
    rate = start.get("rate_hz", 0.0)
    n_train_beats = 0
    if problem.beats is not None and problem.beats.peaks.size:
        n_train_beats = int(np.sum(problem.train[problem.beats.peaks]))
    return base_free_params(start, fit_rate=rate > 0 and n_train_beats >= 2, fit_k=not k_known,
                            fit_E=k_known if fit_E is None else (fit_E and k_known), fit_hill=opt.fit_hill,
                            E_bounds_kPa=(opt.E_min_kPa, opt.E_max_kPa), gamma_ref=gamma_ref,
                            twitch_source=getattr(problem.model, "twitch_source", "hill"))


def E_separability(problem: FitProblem, fit: FitResult, step: float = 1e-2) -> dict:
    """How well the data separate E from the free parameters of ``fit`` (E held there).

    One extra simulation: the Jacobian column of ln E. Returns ``multiple_correlation`` (R of E
    with all free parameters together: √(1 − ‖J̃_E‖²/‖J_E‖²), J̃_E = the part of J_E the other
    columns cannot produce), ``rho_peak`` (the pairwise correlation with the tension peak) and
    ``sigma_lnE`` (1-σ of ln E if it were freed), from the joint covariance of the weighted
    training residual (:func:`~.optimiser.covariance`).
    """
    from .optimiser import Objective  # noqa: PLC0415

    E = float(fit.values["E_kPa"])
    obj = Objective(problem, [], fit.values)
    r0 = obj.fun(np.zeros(0))
    h = float(step)
    up = dict(fit.values, E_kPa=E * float(np.exp(h)))
    rE = Objective(problem, [], up).fun(np.zeros(0))
    jE = (rE - r0) / h
    J = fit.jac
    out = {"multiple_correlation": float("nan"), "rho_peak": float("nan"), "sigma_lnE": float("nan")}
    nE = float(jE @ jE)
    if J.size == 0 or not np.isfinite(nE) or nE <= 0:
        return out
    U, sv, _ = np.linalg.svd(J, full_matrices=False)
    U = U[:, sv > 1e-9 * sv[0]]
    jt = jE - U @ (U.T @ jE)
    out["multiple_correlation"] = float(np.sqrt(max(0.0, 1.0 - float(jt @ jt) / nE)))
    # marginal σ of ln E (Frisch–Waugh: only the part of J_E the others cannot produce informs
    # it; infinite when nothing is left), sandwich-weighted like :func:`~.optimiser.covariance`
    c = row_scale_of(problem, fit.resid.size)
    s2 = float(np.sum((fit.resid / c) ** 2)) / max(fit.resid.size - J.shape[1] - 1, 1)
    nt = float(jt @ jt)
    out["sigma_lnE"] = (float(np.sqrt(s2 * problem.noise.inflation * float(np.sum((c * jt) ** 2)))) / nt
                        if nt > 1e-12 * nE else float("inf"))
    Jf = np.column_stack([J, jE])
    cov = covariance(Jf, fit.chi2, fit.n_resid, problem.noise.inflation, c, fit.resid)
    j = Jf.shape[1] - 1
    if "peak_kPa" in fit.free:
        i = fit.free.index("peak_kPa")
        d = np.sqrt(max(cov[i, i] * cov[j, j], 1e-300))
        out["rho_peak"] = float(cov[i, j] / d)
    return out


def decide_E(problem: FitProblem, fit: FitResult, options: FitOptions,
             free_with_E: list[FreeParam]) -> tuple[FitResult, str | None, dict, str | None]:
    """Whether the data separate E from the other free parameters of ``fit`` (E held there), and
    ``fit`` refitted with E free (``free_with_E``: the free parameters including E) when they do.

    Rules (:func:`fit_base` step 2): E's marginal σ (:func:`E_separability`) must be ≤
    ``max_E_sigma`` in ln E; freed, E must stay inside [``E_min_kPa``, ``E_max_kPa``] with a fitted
    σ ≤ ``max_E_sigma`` and lower χ². Returns (fit, why E stays held or None, separability,
    note on the freed E or None). Also used by the loop after effects are added: an effect can
    make E separable (e.g. a transverse gradient), and an E held at a wrong prior would
    otherwise be absorbed by effects that change the tissue-to-pillar stiffness ratio.
    """
    opt = options
    E0 = opt.E_prior_kPa
    sep = E_separability(problem, fit)
    R, rho, sE = sep["multiple_correlation"], sep["rho_peak"], sep["sigma_lnE"]
    prior = f"{E0:.3g} kPa ({'given' if opt.E_kPa is not None else 'default; give --E-kPa from tension–strain data'})"
    why_held = note = None
    if not (np.isfinite(sE) and sE <= opt.max_E_sigma):
        why_held = (f"E and the active tension cannot be separated with these data (correlation of E with the peak "
                    f"tension ρ = {rho:+.3f}, with all other parameters R = {R:.4f}; E would be uncertain by a factor "
                    f"{np.exp(min(sE, 50.0)):.3g}): E is held at the prior {prior} instead of being reported as fitted, "
                    "and the tension is relative to it")
    else:
        fitE = least_squares_fit(problem, list(free_with_E), fit.values, max_nfev=opt.max_nfev)
        E = fitE.values["E_kPa"]
        sE2 = fitE.sigma.get("E_kPa", float("nan")) / E
        why = E_at_edge(fitE, opt) or E_loose(fitE, opt)
        if why:
            why_held = f"freed, {why} (ρ with the peak tension {rho:+.3f}); held at the prior {prior}"
        elif fitE.chi2 <= fit.chi2:
            fit = fitE
            note = (f"E is separable from the active tension (±{100 * sE2:.0f} %, ρ = {rho:+.3f} with the "
                    f"peak tension) and fitted: {E:.3g} ± {sE2 * E:.2g} kPa (prior {prior}).")
    return fit, why_held, sep, note


def E_at_edge(fit: FitResult, options: FitOptions) -> str | None:
    """Why a *fitted* E (free in ``fit``) is not determined, or None: it ends at an edge of the
    plausible range [``E_min_kPa``, ``E_max_kPa``] (within 2 %, the rule of :func:`decide_E`),
    where its σ means nothing. The loop applies it to every refit (:func:`hold_E`): an effect
    can open a ridge with E — a lever on both pillars is a stiffer pair of pillars and trades
    with E."""
    if "E_kPa" not in fit.free:
        return None
    opt = options
    E = float(fit.values["E_kPa"])
    if E <= opt.E_min_kPa * 1.02 or E >= opt.E_max_kPa / 1.02:
        edge = "top" if E >= opt.E_max_kPa / 1.02 else "bottom"
        return (f"E ran to the {edge} of its plausible range [{opt.E_min_kPa:g}, {opt.E_max_kPa:g}] kPa ({E:.3g} kPa): "
                "not determined by these data")
    return None


def E_loose(fit: FitResult, options: FitOptions) -> str | None:
    """Why a *fitted* E is only loosely determined (1-σ in ln E above ``max_E_sigma``), or None."""
    if "E_kPa" not in fit.free:
        return None
    E = float(fit.values["E_kPa"])
    sE = fit.sigma.get("E_kPa", float("nan")) / E if E > 0 else float("nan")
    if not sE <= options.max_E_sigma:
        return (f"E = {E:.3g} ± {sE * E:.2g} kPa is uncertain by ±{100 * sE:.0f} % (more than the ±{100 * options.max_E_sigma:.0f} % "
                "needed to count as measured): E is not separated from the active tension by these data")
    return None


def hold_E(problem: FitProblem, fit: FitResult, options: FitOptions, why: str, E_kPa: float | None = None,
           source: str | None = None, max_nfev: int | None = None) -> FitResult:
    """``fit`` refitted with E held (at ``E_kPa``, default the prior ``options.E_prior_kPa``;
    ``source`` says where that value comes from) instead of free; the reason ``why`` goes into
    ``held`` so that the report says E is not fitted."""
    E0 = options.E_prior_kPa if E_kPa is None else float(E_kPa)
    if source is None:
        source = f"the prior ({'given' if options.E_kPa is not None else 'default; give --E-kPa from tension–strain data'})"
    at = f"{E0:.3g} kPa, {source}"
    free = [p for p in fit.params if p.key != "E_kPa"]
    new = least_squares_fit(problem, free, dict(fit.values, E_kPa=E0), max_nfev=max_nfev or options.max_nfev)
    new.held = {**getattr(fit, "held", {}), "E_kPa": f"{why}; held at {at}"}
    new.notes = list(new.notes) + [f"{why}: E is held at {at}; the tension and the stiffness ratios are relative to it."]
    return new


def _start_row(name: str, start: dict, fit: FitResult | None, problem: FitProblem) -> dict:
    row = {"start": name, "E_kPa_start": float(start.get("E_kPa", float("nan"))),
           "gamma_start_uN_s_per_um": float(start["gamma_uN_s_per_um"]),
           "relaxation_time_start_s": relaxation_time_s(problem, {**problem.fixed, **start})}
    if fit is not None:
        row.update({"chi2": float(fit.chi2), "rms_train_um": float(fit.rms_train_um),
                    "gamma_uN_s_per_um": float(fit.values["gamma_uN_s_per_um"]),
                    "peak_kPa": float(fit.values["peak_kPa"])})
    return row


def fit_base(run: RunData | FitProblem, options: FitOptions | None = None, *, model=None,
             start: dict | None = None) -> FitResult:
    """Fit the base model to a run folder (``read_run``) or a ready :class:`FitProblem`.

    Procedure (``options``: :class:`FitOptions`):

    1. start points (:func:`~.starts.start_points`): the twitch timing of the activity signal, E at
       the prior, the drag at three relaxation times (quasi-static, the twitch time scale,
       drag-dominated) and the tension amplitude matching the pillar force; ``start_nfev``
       iterations from each with E held at the prior; the lowest χ² wins and is finished
       (``multistart=False`` or a given ``start``: that one start only);
    2. with a calibrated pillar stiffness, E's separability (:func:`E_separability`): when the
       data pin ln E only to worse than ``max_E_sigma`` — in a uniformly activated strip the force
       fixes only the net tension, so E and the peak tension correlate near ±1 — E stays held at
       the prior and the result says so (``fit.held``); otherwise E is freed within
       [``E_min_kPa``, ``E_max_kPa``] and refitted, and held again if it runs to an edge of that
       range or its fitted uncertainty exceeds ``max_E_sigma``.

    ``model``: a forward model instead of the network model (with a run folder only).
    Returns a :class:`FitResult`; ``fit.problem`` holds the problem (data, noise, split) and
    ``fit.info`` the starts, the winner, E's separability, the relaxation time and the RMS of
    predicting no motion.
    """
    t0 = time.perf_counter()
    opt = options or FitOptions()
    problem = run if isinstance(run, FitProblem) else build_problem(run, opt, model=model)
    calls0 = problem.n_calls
    k_known = "pillar_k_uN_per_um" in problem.fixed
    E0 = opt.E_prior_kPa
    if start is not None:
        starts = [("given start", {"E_kPa": E0, **dict(start)})]
    else:
        starts = start_points(problem, E0)
        if not opt.multistart:
            starts = [starts[1] if len(starts) > 1 else starts[0]]
    # drag bounds common to all starts: around the twitch-time-scale drag
    g_ref = float(starts[1][1]["gamma_uN_s_per_um"]) if len(starts) > 1 else float(starts[0][1]["gamma_uN_s_per_um"])
    rows = []
    if len(starts) > 1:
        def trial(start):  # independent of the other starts: run side by side
            return least_squares_fit(problem, base_params_for(problem, start[1], opt, fit_E=False, gamma_ref=g_ref),
                                     start[1], max_nfev=opt.start_nfev)

        n = min(len(starts), problem.concurrency())
        if n > 1:
            with ThreadPoolExecutor(max_workers=n) as ex:
                fits = list(ex.map(trial, starts))
        else:
            fits = [trial(st) for st in starts]
        trials = []
        for (name, v), f in zip(starts, fits):
            trials.append((name, v, f))
            rows.append(_start_row(name, v, f, problem))
        won = int(np.argmin([f.chi2 for _, _, f in trials]))
        won_name, _v, won_fit = trials[won]
        begin = won_fit.values
    else:
        won, (won_name, begin) = 0, starts[0]
        rows.append(_start_row(won_name, begin, None, problem))
    free = base_params_for(problem, begin, opt, fit_E=False, gamma_ref=g_ref)
    fit = least_squares_fit(problem, free, begin, max_nfev=opt.max_nfev)
    notes_extra, held, sep = [], {}, {}
    if k_known:
        fit, why_held, sep, note = decide_E(problem, fit, opt, base_params_for(problem, fit.values, opt, gamma_ref=g_ref))
        if note:
            notes_extra.append(note)
        if why_held:
            held["E_kPa"] = why_held
            notes_extra.append(why_held + ".")
    else:
        held["E_kPa"] = f"no calibrated pillar stiffness: E is held at {E0:.3g} kPa"
        notes_extra.append(
            f"no calibrated pillar stiffness: E is held at {E0:.3g} kPa and forces/stiffness are "
            "relative (motion fixes only ratios); give the pillar stiffness for absolute values."
        )
    fit.notes = [n for n in fit.notes if not (held and n.startswith("E_kPa "))] + notes_extra
    fit.held = held
    for r in rows:
        r["won"] = r["start"] == won_name
    tau = relaxation_time_s(problem, {**problem.fixed, **fit.values})
    fit.info = {
        "starts": rows, "start_won": won_name, "E_prior_kPa": E0, "E_prior_given": opt.E_kPa is not None,
        "E_range_kPa": [opt.E_min_kPa, opt.E_max_kPa], "E_held": "E_kPa" in held,
        "E_separability": sep, "relaxation_time_s": tau, "rise_s": float(fit.values.get("rise_s", float("nan"))),
        "zero_motion": problem.zero_motion(),
    }
    # the model's own error of the pillar deflections (mesh refinement): part of the noise of the
    # force evidence that the acceptance rule reads (diagnose.force_evidence)
    disc = discretisation_error(problem, fit)
    if disc:
        problem.noise.deflection_rel_error = float(disc["rel"])
        fit.info["discretisation"] = disc
    if tau > fit.values.get("rise_s", np.inf):
        fit.notes.append(f"the fit is drag-dominated: relaxation time τ ≈ {tau:.3g} s exceeds the twitch rise time "
                         f"({fit.values['rise_s']:.3g} s), so the motion lags the tension — not the quasi-static "
                         "regime of a tissue in medium; expect model error elsewhere (grid, anchors, regional tension).")
    fit.nfev = problem.n_calls - calls0
    fit.elapsed_s = time.perf_counter() - t0
    return fit


def refined_network(network):
    """The network of ``network``'s grid refined once in each direction, same pillars and rims:
    (R, C) nodes -> (2R, 2C − 1). Every row stands for a band of the tissue's width (its
    tributary share, :mod:`~napari_eht_vp.core.model.network`), so each band is split in two
    with rows at a quarter of the row spacing either side (edge rows extrapolated: the refined
    grid covers the same width); columns get a node half-way between neighbours (the end
    columns, where the connectors start, stay). None for a grid with holes or a single row."""
    from ..model import Network  # noqa: PLC0415

    rows, cols = np.unique(network.row), np.unique(network.col)
    R, C = rows.size, cols.size
    if R < 2 or network.n_nodes != R * C:
        return None
    table = np.full((R, C, 2), np.nan)
    table[np.searchsorted(rows, network.row), np.searchsorted(cols, network.col)] = network.positions_um
    if not np.all(np.isfinite(table)):
        return None
    # rows at fractional indices r ± 1/4 (linear in the row index, extrapolated at the edges)
    up = np.concatenate([table[1:] - table[:-1], table[-1:] - table[-2:-1]])  # towards the next row
    down = np.concatenate([table[1:2] - table[:1], table[1:] - table[:-1]])  # from the previous row
    bands = np.empty((2 * R, C, 2))
    bands[0::2] = table - 0.25 * down
    bands[1::2] = table + 0.25 * up
    fine = np.empty((2 * R, 2 * C - 1, 2))
    fine[:, ::2] = bands
    fine[:, 1::2] = 0.5 * (bands[:, 1:] + bands[:, :-1])
    rr, cc = np.meshgrid(np.arange(2 * R), np.arange(2 * C - 1), indexing="ij")
    return Network.from_grid(fine.reshape(-1, 2), rr.ravel(), cc.ravel(), axis_yx=network.axis_yx,
                             pillar_left_um=network.pillar_left_um, pillar_right_um=network.pillar_right_um,
                             pillar_radius_um=tuple(np.broadcast_to(network.pillar_radius_um, (2,))))


def discretisation_error(problem: FitProblem, fit: FitResult) -> dict:
    """The model's own discretisation error of the pillar deflections at ``fit``: the same
    parameters simulated on the grid refined once in each direction (:func:`refined_network`;
    the drag per node scaled by N/N_fine so that the total drag is the same), and the RMS
    difference of the two pillars' deflections over all frames relative to the RMS deflection.

    The network is not mesh-converged: its deflections change by ~1–3 % between a 5 × 16 grid
    and finer ones (docs/model.md), which is far above the pillar-tracking scatter on clean
    data, so it belongs in the noise of the force evidence (:meth:`~.problem.Noise.deflection_sigma`).
    Returns {"rel": ε, "abs_um": RMS difference µm, "grid": [rows, cols] fine}; empty when the
    problem's model is not the network model or the grid has holes."""
    from .forward import NetworkModel  # noqa: PLC0415

    model = problem.model
    if not isinstance(model, NetworkModel) or fit.prediction is None or fit.prediction.deflection_um is None:
        return {}
    fine_net = refined_network(model.network)
    if fine_net is None:
        return {}
    fine = NetworkModel(fine_net, model.time_s, model.reference_frame, template=model.template)
    values = {**problem.fixed, **fit.values}
    values["gamma_uN_s_per_um"] = float(values["gamma_uN_s_per_um"]) * model.network.n_nodes / fine_net.n_nodes
    pf = fine(values)
    if pf.deflection_um is None or not np.all(np.isfinite(pf.deflection_um)):
        return {}
    d0 = np.asarray(fit.prediction.deflection_um, float)
    diff = np.asarray(pf.deflection_um, float) - d0
    den = float(np.sqrt(np.mean(d0**2)))
    ab = float(np.sqrt(np.mean(diff**2)))
    return {"rel": ab / den if den > 0 else 0.0, "abs_um": ab, "grid": [fine_net.n_rows, fine_net.n_cols]}
