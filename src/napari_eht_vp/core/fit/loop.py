"""The closed loop: fit the base model → diagnose the residual → add the best effect → refit → repeat.

The loop is never told which effect is in the data: every effect of the fitting library
(:mod:`.library`) that the model simulates is a candidate at every step. A candidate whose
linearised estimate an independent measurement of the run contradicts (``FitEffect.check``,
e.g. a drift the static background does not show) is not refitted, so the next one is. It stops when no
candidate passes the acceptance rule (:mod:`.diagnose`), when ``max_effects`` effects have
been added, or when no candidate is left; with nothing added the verdict is
"no missing effect found".
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from ..rundir import RunData
from ..threads import on_one_blas_thread
from .base import E_at_edge, E_loose, base_params_for, build_problem, decide_E, fit_base
from .optimiser import FitResult
from .options import DiagnoseOptions, FitOptions
from .diagnose import (Z_PAIRED, better_than, contradiction, default_candidates, heldout_chi2, heldout_residual,
                       joint_gate, paired_z, refit_with, score_candidates)
from .library import FIT_EFFECTS
from .problem import FitProblem


@dataclasses.dataclass
class LoopStep:
    """One iteration: scores of all candidates, refits of the top ones, the decision."""

    iteration: int
    effects_before: list
    scores: list
    refits: list
    chosen: str | None
    fit: FitResult
    elapsed_s: float
    joint_gates: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "iteration": self.iteration,
            "effects_before": list(self.effects_before),
            "candidate_scores": [s.to_dict() for s in self.scores],
            "refits": [r.to_dict() for r in self.refits],
            "joint_candidates": list(self.joint_gates),
            "chosen": self.chosen,
            "fit": self.fit.to_dict(),
            "rms_train_um": self.fit.rms_train_um,
            "rms_heldout_um": None if not math.isfinite(self.fit.rms_heldout_um) else self.fit.rms_heldout_um,
            "elapsed_s": round(self.elapsed_s, 3),
        }


@dataclasses.dataclass
class LoopReport:
    """Result of :func:`run_loop` (``base_fit`` = base model, ``final_fit`` = with the effects added)."""

    problem: FitProblem
    base_fit: FitResult
    final_fit: FitResult
    steps: list
    effects_added: list
    verdict: str
    not_distinguishable: list
    elapsed_s: float
    run_path: str | None = None
    options: dict = dataclasses.field(default_factory=dict)
    absorbed: list = dataclasses.field(default_factory=list)

    @property
    def rms_before_um(self) -> float:
        return self.base_fit.rms_train_um

    @property
    def rms_after_um(self) -> float:
        return self.final_fit.rms_train_um

    @property
    def heldout_rms_before_um(self) -> float:
        return self.base_fit.rms_heldout_um

    @property
    def heldout_rms_after_um(self) -> float:
        return self.final_fit.rms_heldout_um


def _describe_effect(name: str, fit: FitResult) -> str:
    vals = {k.split(".", 1)[1]: v for k, v in fit.values.items() if k.startswith(name + ".")}
    sig = {k.split(".", 1)[1]: fit.sigma.get(k) for k in fit.values if k.startswith(name + ".")}
    txt = FIT_EFFECTS[name].describe(vals) if name in FIT_EFFECTS else str(vals)
    unc = ", ".join(f"{k} = {vals[k]:.4g} ± {sig[k]:.2g}" for k in vals if sig.get(k) is not None)
    return f"{name}: {txt} [{unc}]"


def _choose(problem, passing: list, z_tie: float = Z_PAIRED):
    """The passing refit to add: the lowest held-out χ² with pure noise weights (the held-out
    likelihood; not the held-out displacement RMS alone — a lever and a softer pillar give the
    same displacements, the force tells them apart — and not the fit's re-weighted χ², in which
    a large force misfit of every candidate outweighs how well they explain the displacements).
    Refits whose held-out χ² is not significantly worse than the best (paired test over the
    held-out residual components: Δχ² < ``z_tie`` standard errors, inflated by the noise
    correlation κ) are tied; among them the one with the fewest effect parameters wins (then the
    lowest χ²): two explanations the held-out data cannot tell apart are not a reason for the
    one with more parameters."""
    if not problem.heldout.any():
        return min(passing, key=lambda r: r.delta_bic)
    res = [heldout_residual(problem, r.fit) for r in passing]
    chi2 = [float(x @ x) for x in res]
    b = int(np.argmin(chi2))

    def tied(i):
        return i == b or paired_z(res[i], res[b], problem.noise.inflation) < z_tie

    def n_params(r):
        return sum(1 for k in r.fit.free if k.split(".", 1)[0] in r.effects)

    pool = [i for i in range(len(passing)) if tied(i)]
    return passing[min(pool, key=lambda i: (n_params(passing[i]), chi2[i]))]


class _StepRefits:
    """The refits of one loop step, each computed once, on up to ``workers`` threads.

    The step's logic asks for refits in its own order (:meth:`get` waits for one); the refits it
    will certainly need are handed in ahead (:meth:`ahead`), and :meth:`after` queues a refit as
    soon as the one it depends on is done, so that independent refits run side by side (the
    network model's kernels release the GIL). A refit depends only on the step's model and the
    effects refitted, never on the other refits, so the decisions are the ones the step makes
    refitting one after another. Leaving the ``with`` block waits for (or cancels) what is left.
    """

    def __init__(self, problem, current, dopt, fopt, E_ref, workers: int):
        self._args = (problem, current, dopt, fopt, E_ref)
        self._ex = ThreadPoolExecutor(max_workers=workers) if workers > 1 else None
        self._jobs: dict[tuple, Future] = {}
        self._lock = threading.Lock()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)

    def _run(self, scores, linear_values):
        problem, current, dopt, fopt, E_ref = self._args
        score = scores[0] if len(scores) == 1 else scores
        return refit_with(problem, current, score, dopt, linear_values=linear_values, fit_options=fopt, E_hold=E_ref)

    def _job(self, scores, linear_values=None, queue=True) -> tuple[Future | None, bool]:
        """(the refit's job, whether the caller is to compute it): an existing job, else one
        queued on the pool (``queue``), else an empty one the caller fills; (None, False) when
        there is no pool to queue on (the refit is then computed when it is asked for)."""
        key = tuple(s.effect for s in scores)
        with self._lock:
            job = self._jobs.get(key)
            if job is not None:
                return job, False
            if queue and self._ex is None:
                return None, False
            job = self._ex.submit(self._run, scores, linear_values) if queue else Future()
            self._jobs[key] = job
            return job, not queue

    def ahead(self, scores, linear_values=None) -> None:
        """Queue the refit with ``scores`` (one score or a pair), which the step will ask for."""
        self._job(list(scores), linear_values)

    def after(self, scores, then) -> None:
        """When the refit with ``scores`` is done, queue the refits ``then(outcome)`` returns
        (lists of scores)."""
        if self._ex is None:
            return

        def queue_next(job):
            if job.cancelled() or job.exception() is not None:
                return
            for nxt in then(job.result()) or ():
                try:
                    self._job(list(nxt))
                except RuntimeError:  # the step is over (the pool shut down)
                    return

        self._job(list(scores))[0].add_done_callback(queue_next)

    def get(self, scores, linear_values=None):
        """The refit with ``scores`` (one score or a pair): waits for it, or computes it here."""
        job, mine = self._job(list(scores), linear_values, queue=False)
        if mine:
            try:
                job.set_result(self._run(list(scores), linear_values))
            except BaseException as exc:
                job.set_exception(exc)
        return job.result()


def _E_reference(fit: FitResult, fopt: FitOptions, what: str) -> tuple | None:
    """(E kPa, where it comes from) when ``fit`` determined E (free, inside its range, σ within
    ``max_E_sigma``): where a later refit that cannot determine E holds it (unless the user gave
    a prior); None otherwise."""
    if "E_kPa" not in fit.free or E_at_edge(fit, fopt) or E_loose(fit, fopt):
        return None
    E, sE = float(fit.values["E_kPa"]), float(fit.sigma.get("E_kPa", math.nan))
    return E, f"where {what} determined it ({E:.3g} ± {sE:.2g} kPa)"


def _step_refits(problem, current, jobs: _StepRefits, eligible, deferred, room, dopt, say):
    """A step's refits (see :func:`run_loop`): the best ``n_refit`` candidates alone, pairs of the
    best ``n_joint`` that the joint gate passes, a pair member alone where an accepted pair must
    earn it, and a deferred field when its linear counterpart is not accepted. Refits the step
    will need are queued on ``jobs`` first; the decisions are taken in this order."""
    singles_first = eligible[: dopt.n_refit]
    for s in singles_first:
        jobs.ahead([s])
    for s in deferred:  # the linear counterpart first; its field once it is known not accepted
        lin = next(x for x in eligible if x.effect == FIT_EFFECTS[s.effect].refines)
        jobs.ahead([lin])
        jobs.after([lin], lambda r, s=s: [] if r.accepted else [[s]])
    gates, passed = [], []
    if room >= 2:
        pool_j = eligible[: dopt.n_joint]
        for a in range(len(pool_j)):
            for b in range(a + 1, len(pool_j)):
                pair = [pool_j[a], pool_j[b]]
                ok, lin, why = joint_gate(problem, current, pair, dopt)
                gates.append({"effects": [x.effect for x in pair], "refitted": ok, "why": why})
                if ok:
                    passed.append((pair, lin))
                    jobs.ahead(pair, lin)
                    # an accepted pair is first compared with its second member alone
                    jobs.after(pair, lambda r, pair=pair: [[pair[1]]] if r.accepted else [])
    refits = []
    for s in singles_first:
        say(f"refitting with {s.effect}")
        refits.append(jobs.get([s]))
    singles = {r.effect: r for r in refits}
    joint = []
    for pair, lin in passed:
        say(f"refitting with {pair[0].effect} + {pair[1].effect} jointly")
        joint.append(jobs.get(pair, lin))
    for r in joint:  # a joint refit must earn each of its effects against the other alone
        if not r.accepted:
            continue
        for name in r.effects:
            other = [e for e in r.effects if e != name]
            if other[0] not in singles:
                sc = next(x for x in eligible if x.effect == other[0])
                say(f"refitting with {sc.effect}")
                singles[sc.effect] = jobs.get([sc])
                refits.append(singles[sc.effect])
            ok, why = better_than(problem, r, singles[other[0]], dopt)
            if not ok:
                r.accepted = False
                r.reason = f"{name} does not earn its place: {why}"
                break
        # and against the best accepted single effect outside the pair: two effects that
        # together do as well as one other (a lever + an anchor for a softer pillar) do not
        # earn the second one
        rivals = [x for x in refits if x.accepted and len(x.effects) == 1 and x.effect not in r.effects]
        if r.accepted and rivals:
            rival = min(rivals, key=lambda x: heldout_chi2(problem, x.fit) if problem.heldout.any() else x.delta_bic)
            ok, why = better_than(problem, r, rival, dopt)
            if not ok:
                r.accepted = False
                r.reason = f"two effects do not earn their place against one: {why}"
    refits += joint
    for s in deferred:
        lin = FIT_EFFECTS[s.effect].refines
        lr = singles.get(lin)
        if lr is None:  # the cheap candidate first, even when it ranked below n_refit
            say(f"refitting with {lin} (before {s.effect}, which refines it)")
            lr = singles[lin] = jobs.get([next(x for x in eligible if x.effect == lin)])
            refits.append(lr)
        if lr.accepted:
            s.note = (s.note + "; " if s.note else "") + f"refines {lin}: refitted once {lin} is in the model"
            continue
        say(f"refitting with {s.effect} ({lin} alone was not accepted)")
        refits.append(jobs.get([s]))
    return refits, gates


@on_one_blas_thread  # the candidates' and fields' SVDs on tall thin matrices
def run_loop(run: RunData | None = None, fit_options: FitOptions | None = None, *,
             diagnose_options: DiagnoseOptions | None = None, candidates: list[str] | None = None,
             problem: FitProblem | None = None, model=None, progress=None) -> LoopReport:
    """Fit → diagnose → add → refit until nothing significant remains.

    Parameters
    ----------
    run : the run folder's data (``read_run``); or pass a ready ``problem`` instead.
    fit_options, diagnose_options : thresholds and sizes (defaults are general-purpose).
    candidates : effect names to consider (default: all library effects the model simulates).
    model : a forward model to use instead of the network model (tests, custom models).
    progress : optional callable(str) for progress messages.
    """
    t0 = time.perf_counter()
    fopt = fit_options or FitOptions()
    dopt = diagnose_options or DiagnoseOptions()
    say = progress or (lambda msg: None)
    if problem is None:
        problem = build_problem(run, fopt, model=model)
    say("fitting the base model")
    base = fit_base(problem, fopt)
    say(f"base fit: RMS {base.rms_train_um:.4g} µm (train), {base.rms_heldout_um:.4g} µm (held out)")
    pool = list(candidates) if candidates is not None else default_candidates()
    current = base
    added: list[str] = []
    steps: list[LoopStep] = []
    not_dist: dict[str, str] = {}
    absorbed: dict[str, dict] = {}
    E_freed: list[str] = []
    E_ref = _E_reference(base, fopt, "the base model")
    it = 0
    while True:
        ts = time.perf_counter()
        remaining = [c for c in pool if c not in added]
        if not remaining or len(added) >= dopt.max_effects:
            break
        it += 1
        scores = score_candidates(problem, current, remaining, dopt)
        say("scores: " + ", ".join(f"{s.effect} {s.statistic:.3g}" for s in scores))
        for s in scores:
            if not s.distinguishable and s.log10_p < math.log10(dopt.alpha):
                not_dist[s.effect] = s.note
        contradicted = {}
        for s in scores:  # independent measurements rule a candidate out before any refit
            why = contradiction(problem, s.effect, s.linear_values, linear=True)
            if why:
                contradicted[s.effect] = why
                s.note = (s.note + "; " if s.note else "") + why
        eligible = [s for s in scores if s.distinguishable and s.log10_p < math.log10(dopt.alpha)
                    and s.explained >= dopt.min_explained and s.effect not in contradicted]
        # a field refines its linear counterpart (FitEffect.refines: the cheap first candidate):
        # while both are candidates the field waits, and is refitted only if the linear effect's
        # refit is not accepted (otherwise it comes back at the next step, on top of it)
        names = {s.effect for s in eligible}
        deferred = [s for s in eligible if getattr(FIT_EFFECTS.get(s.effect), "refines", None) in names]
        eligible = [s for s in eligible if s not in deferred]
        room = dopt.max_effects - len(added)
        with _StepRefits(problem, current, dopt, fopt, E_ref, problem.concurrency()) as jobs:
            refits, gates = _step_refits(problem, current, jobs, eligible, deferred, room, dopt, say)
        for r in refits:
            if r.absorbed_um is None or not r.absorbed_um > 0:  # it did not even help
                continue
            for k, b in r.at_bound.items():
                absorbed[r.effect] = {"effect": r.effect, "parameter": k, "value": float(r.fit.values[k]),
                                      "bound": b, "absorbed_um": r.absorbed_um, "iteration": it}
        passing = [r for r in refits if r.accepted]
        chosen = None
        if passing:
            best = _choose(problem, passing)
            chosen = best.effect
            held_before = current.held.get("E_kPa")
            current = best.fit
            added.extend(best.effects)
            for e in best.effects:
                not_dist.pop(e, None)
            if "E_kPa" in current.held and current.held["E_kPa"] != held_before:
                say(f"E held: {current.held['E_kPa']}")  # this step's refit held it
            elif "E_kPa" in current.held and "E_kPa" not in current.free and "pillar_k_uN_per_um" in problem.fixed:
                # an effect can make E separable from the tension: held at a wrong prior, E's misfit
                # would otherwise be absorbed by the next effects (levers, anchors) instead
                E_param = [p for p in base_params_for(problem, current.values, fopt) if p.key == "E_kPa"]
                freed, _why, _sep, note = decide_E(problem, current, fopt, list(current.params) + E_param)
                if note and not E_at_edge(freed, fopt):
                    current = freed
                    E_freed.append(f"after {chosen}: {note}")
                    say(note)
            E_ref = _E_reference(current, fopt, f"the model with {chosen}") or E_ref
            say(f"added {chosen}: RMS {current.rms_train_um:.4g} µm (train), {current.rms_heldout_um:.4g} µm (held out)")
        before = added if chosen is None else added[: len(added) - len(best.effects)]
        steps.append(LoopStep(it, list(before), scores, refits, chosen, current, time.perf_counter() - ts, gates))
        if chosen is None:
            break
    if added:
        verdict = "added " + "; then ".join(_describe_effect(e, current) for e in added)
        verdict += ". No further significant effect."
    else:
        verdict = "no missing effect found"
    if "E_kPa" in base.held and "E_kPa" not in current.free and "E_kPa" not in current.held:
        current.held = {**current.held, "E_kPa": base.held["E_kPa"]}  # still held at the prior
    if E_freed and "E_kPa" in current.free:
        verdict += " " + " ".join(E_freed)
    elif "E_kPa" in current.held and current.held["E_kPa"] != base.held.get("E_kPa"):  # an effect opened a ridge
        verdict += ("" if verdict.endswith(".") else ".") + (
            f" E is not determined: {current.held['E_kPa']}; the tension and the stiffness ratios are relative to it.")
    loose = E_loose(current, fopt)
    if loose:
        verdict += ("" if verdict.endswith(".") else ".") + f" {loose}; read it as a range, not a measurement."
    floor = problem.noise.sigma_disp_um * math.sqrt(2.0)
    peak = max(problem.measured.peak_disp_um(), 1e-12)
    if current.rms_train_um > 2.0 * floor:
        verdict += ("" if verdict.endswith(".") else ".") + (f" Note: the model still leaves {current.rms_train_um:.3g} µm RMS ({100 * current.rms_train_um / peak:.0f} % "
                    f"of the peak displacement, {current.rms_train_um / floor:.1f}× the noise floor of {floor:.3g} µm): "
                    "the data hold structure that no effect of the library explains; see the residual patterns.")
    stuck = [a for e, a in absorbed.items() if not set(e.split(" + ")) <= set(added)]
    if stuck:
        verdict += " Not found (parameter at the bound of its range even after widening; the misfit it absorbs is reported, not an effect): " + "; ".join(
            f"{a['effect']} ({a['parameter']} = {a['value']:.3g} at {a['bound']:.3g}"
            + (f", absorbs {a['absorbed_um']:.3g} µm RMS" if a["absorbed_um"] is not None else "") + ")" for a in stuck) + "."
    nd = [{"effect": k, "note": v} for k, v in not_dist.items()]
    rep = LoopReport(problem, base, current, steps, added, verdict, nd, time.perf_counter() - t0,
                     run_path=None if run is None else str(run.path),
                     options={"fit": fopt.to_dict(), "diagnose": dopt.to_dict()}, absorbed=stuck)
    return rep
