"""Translation between the widgets' state (plain data read from layers) and the core
:class:`napari_eht_vp.core.session.Session` file — the same file ``eht-vp track --session``
reads, so a session prepared in napari can be run on the command line and vice versa.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def state_to_session(state: dict):
    """A ``Session`` from the Setup widget's :meth:`state` dict (``flow``/``beats``/``model``/``fit``/
    ``diagnose`` optional: the Track, Model and Fit widgets add theirs)."""
    from ...core.pillars import PillarParams
    from ...core.session import Session

    pillars = state.get("pillar_params") or PillarParams()
    if isinstance(pillars, dict):
        pillars = PillarParams.from_dict(pillars)
    if state.get("pillars"):
        pillars = pillars.replace(left=state["pillars"]["left"], right=state["pillars"]["right"])
    kwargs = dict(
        video=state.get("video_path"), channel=state.get("channel"), z=state.get("z"),
        position=state.get("position"), fps=state.get("fps"), pixel_size_um=state.get("pixel_size_um"),
        roi=None if state.get("roi") is None else np.asarray(state["roi"], float).tolist(),
        grid=state.get("grid"), pillars=pillars,
    )
    for name in ("flow", "beats", "model", "fit", "diagnose"):
        if state.get(name) is not None:
            kwargs[name] = state[name]  # Params objects or their dicts (Session validates both)
    session = Session(**kwargs)
    parts = state.get("particles")  # a ParticleGrid (or positions, ids, rows, cols)
    if isinstance(parts, tuple):
        session.set_particles(*parts)
    elif parts is not None:
        session.set_particles(parts)
    return session


def session_to_state(session) -> dict:
    """The Setup widget's state dict from a ``Session``."""
    pil = session.pillars
    pillars = None
    if pil.left and pil.right:
        pillars = {"left": np.asarray(pil.left, float).reshape(-1, 2).tolist(),
                   "right": np.asarray(pil.right, float).reshape(-1, 2).tolist()}
    parts = session.particles if session.particles else None  # a ParticleGrid (None: none or empty)
    return {
        "video_path": session.video, "channel": session.channel, "z": session.z,
        "position": session.position, "fps": session.fps, "pixel_size_um": session.pixel_size_um,
        "roi": None if session.roi is None else np.asarray(session.roi, float), "grid": session.grid,
        "particles": parts, "pillars": pillars, "pillar_params": pil.replace(left=None, right=None),
        "flow": session.flow, "beats": session.beats, "model": session.model,
        "fit": session.fit, "diagnose": session.diagnose,
    }


def session_of_run(run_dir):
    """The ``session.json`` of a results folder (what ``eht-vp track`` ran with), or None when the
    folder has none or it cannot be read (the run itself is still shown)."""
    from ...core.session import Session

    if run_dir is None:
        return None
    path = Path(run_dir) / "session.json"
    try:
        return Session.load(path) if path.is_file() else None
    except Exception:  # noqa: BLE001 - an unreadable session: the run itself is still shown
        return None


def save_session_file(path, state: dict) -> Path:
    return state_to_session(state).save(path)


def load_session_file(path) -> dict:
    from ...core.session import Session

    return session_to_state(Session.load(path))
