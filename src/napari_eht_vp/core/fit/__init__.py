"""Closed loop: fit the mechanical model to tracks and force, analyse the residual, diagnose
missing physical effects, and report.

Public API::

    fit_base(run, options=None) -> FitResult
    run_loop(run, fit_options=None, diagnose_options=None) -> LoopReport
    write_report(report_or_fit, out_dir) -> Path       # report.json, report.md, figures
"""

from .base import FitOptions, FitResult, build_problem, fit_base, least_squares_fit, make_problem
from .diagnose import DiagnoseOptions, score_candidates
from .library import FIT_EFFECTS, FitEffect, FitParam, register_effect
from .loop import LoopReport, run_loop
from .problem import FitProblem, Measured, Prediction

__all__ = [
    "FitOptions", "FitResult", "build_problem", "fit_base", "least_squares_fit", "make_problem",
    "DiagnoseOptions", "score_candidates", "FIT_EFFECTS", "FitEffect", "FitParam", "register_effect",
    "LoopReport", "run_loop", "FitProblem", "Measured", "Prediction", "write_report", "residual_analysis",
]


def __getattr__(name):  # report pulls in matplotlib lazily
    if name in ("write_report", "residual_analysis"):
        from . import report

        return getattr(report, name)
    raise AttributeError(name)
