"""``eht-vp fit`` and ``eht-vp loop`` on a simulated run folder written with write_run."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core" / "fit"))

from synth import make_run  # noqa: E402

from napari_eht_vp.cli import main  # noqa: E402
from napari_eht_vp.core.rundir import write_run  # noqa: E402

REQUIRED = ("rms_before_um", "rms_after_um", "heldout_rms_before_um", "heldout_rms_after_um", "effects_added",
            "steps", "verdict")


@pytest.fixture(scope="module")
def drift_run(tmp_path_factory):
    run, _ = make_run({"rigid_drift": {"drift_y_um_s": 2.0, "drift_x_um_s": -3.0}}, seed=7, rows=4, cols=9,
                      length_um=900.0, width_um=240.0, duration_s=2.3, sd_um=0.08)
    d = tmp_path_factory.mktemp("run")
    write_run(d, run.tracks, run.force, run.summary)
    return d


def test_fit_cli_writes_report(drift_run, tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["fit", str(drift_run), "--out", str(out), "--quiet"]) == 0
    rep = json.loads((out / "report.json").read_text())
    for k in REQUIRED:
        assert k in rep
    assert rep["kind"] == "fit" and rep["effects_added"] == [] and rep["steps"] == []
    assert rep["rms_before_um"] == rep["rms_after_um"] > 0
    names = {p["name"] for p in rep["final_fit"]["parameters"]}
    assert {"E_kPa", "gamma_uN_s_per_um", "peak_kPa", "onset_s", "rise_s", "decay_s"} <= names
    for f in rep["figures"]:
        assert (out / f).stat().st_size > 1000
    md = (out / "report.md").read_text()
    assert "Base-model fit" in md and "residual_maps.png" in md
    assert "base fit: RMS" in capsys.readouterr().out


def test_loop_cli_finds_drift(drift_run, tmp_path, capsys):
    out = tmp_path / "loop"
    rc = main(["loop", str(drift_run), "--out", str(out), "--quiet", "--effects", "rigid_drift,activation_delay,pillar_asymmetry"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["effects_added"] == ["rigid_drift"], rep["verdict"]
    assert rep["rms_after_um"] < rep["rms_before_um"] / 3
    assert rep["heldout_rms_after_um"] < rep["heldout_rms_before_um"]
    step = rep["steps"][0]
    assert step["chosen"] == "rigid_drift"
    assert {s["effect"] for s in step["candidate_scores"]} == {"rigid_drift", "activation_delay", "pillar_asymmetry"}
    vals = rep["final_fit"]["values"]
    assert vals["rigid_drift.drift_x_um_s"] == pytest.approx(-3.0, rel=0.15)
    assert vals["rigid_drift.drift_y_um_s"] == pytest.approx(2.0, rel=0.15)
    assert "rigid_drift" in (out / "report.md").read_text()
    assert "verdict: added rigid_drift" in capsys.readouterr().out


def test_cli_errors_are_clear(tmp_path, capsys):
    assert main(["loop", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "no tracks.csv" in capsys.readouterr().err


def test_fit_and_loop_read_their_options_from_a_session_and_flags_win(tmp_path, capsys):
    """--session: the session's fit/diagnose entries (the E prior saved with the session) are the
    options; a flag given on the command line wins over them (cheap: the options are built and
    checked before the run folder is read)."""
    from napari_eht_vp.cli import build_parser
    from napari_eht_vp.cli.fit import _diagnose_options, _options
    from napari_eht_vp.core.fit.options import DiagnoseOptions, FitOptions
    from napari_eht_vp.core.session import Session

    path = Session(fit=FitOptions(E_kPa=50.0, E_min_kPa=5.0, max_rows=4),
                   diagnose=DiagnoseOptions(max_effects=1, alpha=0.01)).save(tmp_path / "s.json")
    parse = build_parser().parse_args
    sess = Session.load(path)
    opts = _options(parse(["fit", "RUN", "--out", "o", "--session", str(path)]), sess)
    assert (opts.E_kPa, opts.E_min_kPa, opts.max_rows, opts.max_cols) == (50.0, 5.0, 4, FitOptions().max_cols)
    opts = _options(parse(["fit", "RUN", "--out", "o", "--session", str(path), "--E-kPa", "30", "--max-rows", "6"]),
                    sess)
    assert (opts.E_kPa, opts.E_min_kPa, opts.max_rows) == (30.0, 5.0, 6)  # the flags win, the rest stays
    assert _options(parse(["fit", "RUN", "--out", "o"])) == FitOptions()  # no session: the defaults
    args = parse(["loop", "RUN", "--out", "o", "--session", str(path), "--bic-threshold", "20"])
    assert _diagnose_options(args, sess) == DiagnoseOptions(max_effects=1, alpha=0.01, bic_threshold=20.0)
    # end to end: the session's prior 50 kPa meets the range of --E-range -> refused before any fitting
    assert main(["fit", str(tmp_path), "--out", str(tmp_path / "o"), "--session", str(path), "--E-range", "1,20"]) == 2
    err = capsys.readouterr().err
    assert "E prior 50.0 kPa lies outside the plausible range [1.0, 20.0]" in err
    cmds = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name in ("fit", "loop"):  # --help says that the flags win
        assert "a flag given here wins over the session" in " ".join(cmds[name].format_help().split())
