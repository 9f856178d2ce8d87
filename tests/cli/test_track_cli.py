"""``eht-vp track`` end to end from disk: SyntheticRecording.save → CLI → run folder."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from napari_eht_vp.cli import main
from napari_eht_vp.core.rundir import read_run
from napari_eht_vp.core.synthetic import AnalyticContraction, SyntheticParams, generate
from napari_eht_vp.core.twitch import HillTwitch
from napari_eht_vp.core.video import write_tiff

K = 2.677


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    sp = SyntheticParams(shape_yx=(140, 400), n_frames=60, fps=100.0, noise_sigma=0.002, seed=11)
    tw = HillTwitch.from_metrics(0.07, 0.05, 0.11, rate_hz=3.0, onset_s=0.03)
    rec = generate(sp, AnalyticContraction(sp, peak_displacement_px=1.5, twitch=tw))
    folder = rec.save(tmp_path_factory.mktemp("synth"))
    return rec, Path(folder)


def test_track_cli_from_disk(saved, tmp_path, capsys):
    rec, folder = saved
    out = tmp_path / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["track", str(folder / "video.tif"), "--roi", str(folder / "roi.json"),
                     "--pillars", str(folder / "pillars.json"), "--pillar-stiffness", str(K),
                     "--rows", "4", "--cols", "12", "--reference-frame", "0", "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert captured.out.strip() == str(out)
    run = read_run(out)
    assert run.tracks.n_tracks == 48 and run.tracks.fps == 100.0 and run.tracks.pixel_size_um == 4.0
    # force from a realistic 1.5 px peak pillar deflection, within 3 % of the truth
    truth = rec.truth.force_uN(K)
    assert abs(run.force.force_uN.max() - truth.force_uN.max()) / truth.force_uN.max() < 0.03
    # VP tracks against the truth
    true = rec.truth.positions_px(run.tracks.positions_px[0])
    assert float(np.sqrt(((run.tracks.positions_px - true) ** 2).sum(-1).mean())) < 0.05
    s = json.loads((out / "summary.json").read_text())
    assert s["grid"]["rows"] == 4 and s["flow"]["reference_frame"] == 0 and s["pillar_stiffness_uN_per_um"] == K
    assert (out / "beats.csv").is_file() and (out / "pillars.csv").is_file()


def test_track_cli_session_and_pillar_mask(saved, tmp_path, capsys):
    rec, folder = saved
    import tifffile

    tifffile.imwrite(tmp_path / "pillars.tif", rec.params.pillar_mask())
    from napari_eht_vp.core.session import Session

    Session(video=str(folder / "video.tif"), roi=json.loads((folder / "roi.json").read_text())).save(
        tmp_path / "s.json")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["track", "--session", str(tmp_path / "s.json"), "--pillar-mask", str(tmp_path / "pillars.tif"),
                     "--method", "dis", "--spacing-um", "40", "--out", str(tmp_path / "run2"), "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    s = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert s["flow"]["method"] == "dis" and s["grid"]["spacing_um"] == 40
    np.testing.assert_allclose(s["pillars"]["left"], [rec.params.pillar_left_yx], atol=0.05)
    # without --pillar-stiffness: deflection only, with a warning
    assert "stiffness" in captured.err
    assert run_force_empty(tmp_path / "run2")


def run_force_empty(run_dir):
    run = read_run(run_dir)
    return run.force is not None and not run.force.has_force


def test_missing_fps_and_pixel_size_name_the_flags(saved, tmp_path, capsys):
    rec, folder = saved
    bare = write_tiff(tmp_path / "bare.tif", rec.frames[:8])
    code = main(["track", str(bare), "--roi", str(folder / "roi.json"), "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "--fps" in err
    code = main(["track", str(bare), "--roi", str(folder / "roi.json"), "--fps", "100", "--out",
                 str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "--pixel-size" in err


def test_bad_input_files(saved, tmp_path, capsys):
    rec, folder = saved
    (tmp_path / "bad.json").write_text("{oops")
    code = main(["track", str(folder / "video.tif"), "--roi", str(tmp_path / "bad.json"), "--out",
                 str(tmp_path / "r"), "--quiet"])
    assert code == 2 and "not valid JSON" in capsys.readouterr().err
    (tmp_path / "p.json").write_text(json.dumps({"left": [[10, 10]]}))
    code = main(["track", str(folder / "video.tif"), "--roi", str(folder / "roi.json"), "--pillars",
                 str(tmp_path / "p.json"), "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2 and '"right"' in capsys.readouterr().err
    (tmp_path / "p2.json").write_text(json.dumps({"left": [[10, -50]], "right": [[10, 390]]}))
    code = main(["track", str(folder / "video.tif"), "--roi", str(folder / "roi.json"), "--pillars",
                 str(tmp_path / "p2.json"), "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2 and "outside" in capsys.readouterr().err
    code = main(["track", str(folder / "video.tif"), "--roi", str(folder / "roi.json"), "--rows", "0",
                 "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2 and "rows" in capsys.readouterr().err
    code = main(["track", str(tmp_path / "nope.tif"), "--auto-roi", "--out", str(tmp_path / "r"), "--quiet"])
    assert code == 2 and "no such file" in capsys.readouterr().err
