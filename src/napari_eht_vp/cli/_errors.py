"""Core errors and warnings as the CLI shows them: the one table from ``param`` to ``eht-vp`` flags.

Core messages name the quantity or the Python argument, never a flag; an error or warning
carries ``param`` (see :mod:`napari_eht_vp.core.errors`). The CLI appends the flag(s) of the
running sub-command that set that input (a flag the sub-command does not have is left out).
"""

from __future__ import annotations

import argparse

from ..core.errors import user_message

#: core ``param`` → the ``eht-vp`` flags (or positional arguments) that set it, in any sub-command
PARAM_FLAGS: dict[str, tuple[str, ...]] = {
    "video": ("VIDEO", "--video"),
    "fps": ("--fps",),
    "pixel_size_um": ("--pixel-size",),
    "roi": ("--roi", "--auto-roi"),
    "pillars": ("--pillars", "--pillar-mask"),
    "pillars.stiffness_uN_per_um": ("--pillar-stiffness",),
    "reference_frame": ("--reference-frame",),
    "grid.rows": ("--rows",),
    "grid.cols": ("--cols",),
    "grid.spacing_um": ("--spacing-um",),
    "grid.inset_px": ("--inset",),
    "beats.tissue_thickness_um": ("--tissue-thickness",),
    "beats.cross_section_um2": ("--cross-section",),
    "beats.cross_section_shape": ("--cross-section-shape",),
    "out_dir": ("--out",),
    "time_axis": ("--time-axis",),
    "channel": ("--channel",),
    "z": ("--z",),
    "position": ("--position",),
    "out_path": ("--out",),
    "twitch_source": ("--active-tension",),
    # FitOptions ("fit.") and DiagnoseOptions ("diagnose.") of eht-vp fit / loop (also --session)
    "fit.E_kPa": ("--E-kPa", "--E-range"),
    "fit.heldout": ("--heldout",),
    "fit.force_weight": ("--force-weight",),
    "fit.twitch_source": ("--active-tension",),
    "fit.pillar_rim": ("--pillar-attachment",),
    "fit.max_rows": ("--max-rows",),
    "fit.max_cols": ("--max-cols",),
    "fit.E_min_kPa": ("--E-range",),
    "fit.E_max_kPa": ("--E-range",),
    "diagnose.max_effects": ("--max-effects",),
    "diagnose.bic_threshold": ("--bic-threshold",),
    "diagnose.min_heldout_gain": ("--min-heldout-gain",),
    "pillars.method": ("--pillar-method",),
    "flow.method": ("--method",),
    "flow.mode": ("--mode",),
    "movie.magnify": ("--magnify",),
    "movie.fps": ("--fps",),
    "movie.scale": ("--scale",),
    "movie.frames": ("--frames",),
    "synthetic.n_frames": ("--frames",),
    "synthetic.shape_yx": ("--shape",),
    "synthetic.noise_sigma": ("--noise",),
    "synthetic.photons_full_scale": ("--photons",),
    "synthetic.psf_sigma_px": ("--psf-sigma",),
    "synthetic.flicker_sigma": ("--flicker",),
    "synthetic.dtype": ("--dtype",),
    "himces.rate_hz": ("--rate",),
    "himces.mode": ("--mode", "--himces-mode"),
    "himces.condition": ("--condition", "--himces-condition"),
    "himces.severity": ("--severity", "--himces-severity"),
    "himces.nai_mM": ("--nai-mM", "--himces-nai-mM"),
    "model": ("--params",),
    # Network.rectangular's arguments (eht-vp simulate without --session) and the rim radius
    "rows": ("--rows",),
    "cols": ("--cols",),
    "length_um": ("--length-um",),
    "width_um": ("--width-um",),
    "pillar_gap_um": ("--pillar-gap-um",),
    "pillar_radius_um": ("--pillar-attachment",),
    # a key ending in "." stands for every param below it that has no entry of its own
    "model.": ("--params",),
    "synthetic.": ("--params",),
}

#: core ``param`` values that no ``eht-vp`` flag sets (why), so the CLI adds nothing for them
PARAMS_WITHOUT_FLAG: dict[str, str] = {
    "cache": "flow caches are kept and reopened by the napari widgets and by scripts",
    "particles": "the edited virtual particles: the session file or the GUI's 1. Setup",
    "fit": "the session file's 'fit' entry (FitOptions; the message names the file)",
    "diagnose": "the session file's 'diagnose' entry (DiagnoseOptions; the message names the file)",
    "fit.": "fit settings without a flag: the 'fit' entry of the session file (--session; the message names "
            "the file), Python (FitOptions) or the GUI's 4. Fit",
    "diagnose.": "loop settings without a flag: the 'diagnose' entry of the session file (--session; the message "
                 "names the file), Python (DiagnoseOptions) or the GUI's 4. Fit",
    "flow.": "flow solver settings: the session file, Python (FlowParams) or the GUI's 2. Track",
    "grid.": "grid settings without a flag: the session file, Python (GridParams) or the GUI's 1. Setup",
    "pillars.": "pillar settings without a flag: the session file, Python (PillarParams) or the GUI's 1. Setup",
    "beats.": "beat detection settings: the session file, Python (BeatParams) or the GUI's 2. Track",
    "movie.": "movie settings without a flag: Python (MovieParams)",
    "himces.": "hiMCES settings without a flag: Python (HimcesSettings)",
}


def _names(parser: argparse.ArgumentParser) -> set[str]:
    """The option strings and positional metavars of one sub-command's parser."""
    names: set[str] = set()
    for action in parser._actions:  # argparse keeps no public list of its arguments
        names.update(action.option_strings)
        if not action.option_strings and isinstance(action.metavar or action.dest, str):
            names.add(action.metavar or action.dest.upper())
    return names


def command_flags(parser: argparse.ArgumentParser | None) -> dict[str, tuple[str, ...]]:
    """:data:`PARAM_FLAGS` restricted to the flags ``parser`` (a sub-command's) has; all without one."""
    if parser is None:
        return dict(PARAM_FLAGS)
    have = _names(parser)
    out = {}
    for param, flags in PARAM_FLAGS.items():
        mine = tuple(f for f in flags if f in have)
        if mine:
            out[param] = mine
    return out


def cli_message(exc, parser: argparse.ArgumentParser | None = None) -> str:
    """``exc``'s message (an :class:`EHTError` or a warning) followed by "Use --flag." for its ``param``."""
    return user_message(exc, command_flags(parser), "Use {}.")
