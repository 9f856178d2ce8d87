"""The closed loop on the real microbundle recording (issue 10 item 7; docs/real_data_loop).

The movie is tracked as a user does (``eht-vp track --auto-roi --pillar-mask ... --pillar-stiffness
2.677``). The documented run (``eht-vp loop``, every library effect a candidate, 4–9 min on 2 shared
cores) adds ``contractility_field`` and ``transverse_expansion``; E, determined by the base fit
(86 ± 12 kPa), is no longer separable from the tension once the field is in (± 80 %), so it is
held where the base put it and the report says so. The lever (``attachment_height``) that matches
the pillar force lowers the pooled held-out χ² by only 8.8 % there, but the force misfit above its
honest noise by ~80 %: it is accepted on the force (docs/closed_loop.md §4; the full search adds it
jointly with the widening at step 2: 1.323 / 1.371 µm, force 0.28 / 0.95 µN). Here, to keep the test
to 3–5 min, :func:`run_loop` runs with its defaults on the field and the widening, and the lever
is then refitted on that model with :func:`refit_with` (E rule included). Tolerances come from the
spread between the search paths measured:

* the data: predicting no motion 3.13 / 3.17 µm, noise floor ≈ 0.10 µm; the base 2.79 / 2.78 µm;
* field + widening: held-out ≤ 1.56 µm (1.478–1.498), E not reported as fitted (held inside its
  plausible range, the report saying why), the left part of the tissue off (left two fifths
  ≤ 0.5× the mean active tension, right fifth ≥ 1.5×), the widening of the right two-thirds at the
  force peaks (+2.0 % edge rows, +3.1 % rows 1–3) reproduced to within 0.5 percentage points where
  the base model gives +0.1 %;
* + lever: held-out ≤ 1.45 µm (1.366–1.372), the pillar force within 1 µN RMS held out (0.94–0.95
  µN), the pillar deflection ratio (0.55) reproduced through h_R/h_L (1.37).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytestmark = [pytest.mark.realdata, pytest.mark.slow]

#: the effects every search path measured adds (docs/real_data_loop adds the lever besides)
FOUND = ["contractility_field", "transverse_expansion"]


def _widening(problem, disp_um, peaks) -> dict:
    """Axial strain and width change (%) of the right two-thirds of the VP grid at ``peaks``:
    edge rows (first to last) and inner rows (second to second-last), mean over the peaks."""
    m = problem.measured
    a = np.asarray(m.axis_yx, float)
    q = np.array([a[1], -a[0]])
    R, C = int(m.row.max()) + 1, int(m.col.max()) + 1
    rest = np.full((R, C, 2), np.nan)
    rest[m.row, m.col] = m.rest_um
    pos = np.full((len(peaks), R, C, 2), np.nan)
    pos[:, m.row, m.col] = m.rest_um[None] + disp_um[peaks]
    s, s0 = pos @ a, rest @ a
    t, t0 = pos @ q, rest @ q
    right = slice(C // 3, C)
    axial = (np.diff(s, axis=2) / np.diff(s0, axis=1)[None] - 1)[:, :, right]
    edge = (t[:, -1] - t[:, 0]) / (t0[-1] - t0[0]) - 1
    inner = (t[:, -2] - t[:, 1]) / (t0[-2] - t0[1]) - 1
    return {"axial": 100 * float(np.nanmean(axial)), "edge": 100 * float(np.nanmean(edge[:, right])),
            "inner": 100 * float(np.nanmean(inner[:, right]))}


@pytest.fixture(scope="module")
def real_loop(shared_data, tmp_path_factory):
    from napari_eht_vp.cli import main
    from napari_eht_vp.core.fit import FitOptions, run_loop
    from napari_eht_vp.core.fit.diagnose import refit_with, score_candidates
    from napari_eht_vp.core.rundir import read_run

    out = tmp_path_factory.mktemp("real") / "run"
    rc = main(["track", str(shared_data / "microbundle_real_100f.tif"), "--out", str(out), "--auto-roi",
               "--pillar-mask", str(shared_data / "microbundle_real_100f_pillars.tif"),
               "--pillar-stiffness", "2.677", "--quiet", "--no-figures"])
    assert rc == 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        opt = FitOptions()
        rep = run_loop(read_run(out), opt, candidates=FOUND)
        score = score_candidates(rep.problem, rep.final_fit, ["attachment_height"])[0]
        base = rep.base_fit
        lever = refit_with(rep.problem, rep.final_fit, score, fit_options=opt,
                           E_hold=(base.values["E_kPa"], "where the base model determined it"))
    return rep, lever


def test_real_recording_data_and_base(real_loop):
    rep, _ = real_loop
    zm = rep.problem.zero_motion()
    # measured 3.130 / 3.174 um: the motion the model has to explain
    assert 3.0 < zm["rms_train_um"] < 3.3 and 3.0 < zm["rms_heldout_um"] < 3.3
    floor = rep.problem.noise.sigma_disp_um * np.sqrt(2.0)
    assert 0.07 < floor < 0.14  # measured 0.103 um
    # the base model explains ~11 % of the RMS: measured 2.789 / 2.782 um, force 2.24 / 2.46 uN
    assert 2.6 < rep.rms_before_um < 2.95 and 2.6 < rep.heldout_rms_before_um < 2.95
    assert rep.base_fit.force_rms_heldout_uN > 2.0


def test_real_recording_field_and_widening(real_loop):
    rep, _ = real_loop
    assert set(rep.effects_added) == set(FOUND), rep.verdict
    fit = rep.final_fit
    # half of the old base's 3.12 um held out: measured 1.478 (full search) / 1.482-1.498 um (other paths)
    assert rep.heldout_rms_after_um <= 1.56, rep.verdict
    assert rep.heldout_rms_after_um <= 0.56 * rep.heldout_rms_before_um  # measured 0.53-0.54
    # the base determines E (86 +- 12 kPa); with the field it is loose (94 +- 76 kPa, or at the range top
    # with the lever): not reported as fitted, held inside the plausible range, and the report says why
    assert "E_kPa" in rep.base_fit.free and 60.0 < rep.base_fit.values["E_kPa"] < 100.0
    assert "E_kPa" not in fit.free and "E_kPa" in fit.held, fit.held
    assert "not separated" in fit.held["E_kPa"] or "not determined" in fit.held["E_kPa"]
    assert "E is not determined" in rep.verdict
    assert 1.0 <= fit.values["E_kPa"] <= 100.0


def test_real_recording_lever_matches_the_force(real_loop):
    """The documented final model (field + lever + widening): the pillar force within 1 uN RMS."""
    rep, lever = real_loop
    fit = lever.fit
    # the force is its own evidence (its misfit is far above the model's 0.18 % discretisation error
    # and the 0.067 um tracking scatter): accepted although the pooled held-out chi2 falls < 10 %
    assert lever.accepted and lever.reason.startswith("accepted on the force"), lever.reason
    assert rep.problem.noise.deflection_rel_error < 0.01  # measured 0.0018 (E 86 kPa)
    # measured 1.372 (full search, step 3) / 1.366 um (E at the range top, held at 94 kPa); force 0.27 /
    # 0.95 uN fitted / held out, against 2.17 / 2.34 uN without the lever
    assert fit.rms_heldout_um <= 1.45 and fit.rms_train_um <= 1.4
    assert fit.force_rms_train_uN <= 0.5 and fit.force_rms_heldout_uN <= 1.0
    assert fit.force_rms_heldout_uN < 0.5 * rep.final_fit.force_rms_heldout_uN
    # E is not fitted there either (held; the lever's common height trades with E) and stays in range
    assert "E_kPa" not in fit.free and 1.0 <= fit.values["E_kPa"] <= 100.0
    # the part of the lever the data pin: h_R/h_L = 1.37 (1.36 with E allowed up to 1000 kPa)
    v = fit.values
    ratio = v["attachment_height.right"] / v["attachment_height.left"]
    assert 1.2 < ratio < 1.55, ratio
    dm = rep.problem.measured.deflection_um
    dp = fit.prediction.deflection_um
    d0 = rep.final_fit.prediction.deflection_um
    meas = np.nanmax(np.abs(dm[:, 0])) / np.nanmax(np.abs(dm[:, 1]))
    model = np.nanmax(np.abs(dp[:, 0])) / np.nanmax(np.abs(dp[:, 1]))
    without = np.nanmax(np.abs(d0[:, 0])) / np.nanmax(np.abs(d0[:, 1]))
    # measured 0.546 (peaks 4.65 / 8.52 um), with the lever 0.562; without it both pillars alike (1.00)
    assert 0.5 < meas < 0.6 and abs(model - meas) < 0.05 and without > 0.9


def test_real_recording_where_contraction_is_weaker(real_loop):
    for fit in (real_loop[0].final_fit, real_loop[1].fit):
        v = fit.values
        keys = sorted(k for k in v if k.startswith("contractility_field."))
        layout = keys[0].split(".")[1].split("_")[0][1:]
        R, C = map(int, layout.split("x"))
        M = np.array([[v[f"contractility_field.m{layout}_{i}_{j}"] for j in range(C)] for i in range(R)])
        cols = M.mean(axis=0)
        n = max(1, round(0.4 * C))
        # measured (5 x 5) column means: full search 0.33, 0.27, 1.12, 1.21, 1.87; field + widening
        # 0.31-0.45, 0.03-0.10, 1.2, 0.9-1.0, 2.3-2.4
        assert cols[:n].mean() <= 0.5, cols
        assert cols[-1] >= 1.5, cols


def test_real_recording_widening_is_active_and_reproduced(real_loop):
    rep, lever = real_loop
    problem = rep.problem
    f = problem.measured.deflection_um.mean(axis=1)
    from napari_eht_vp.core.peaks import find_peaks

    peaks, _ = find_peaks(f, distance=10)
    peaks = peaks[f[peaks] >= 0.6 * np.nanmax(f)]
    assert len(peaks) == 4
    meas = _widening(problem, problem.measured.disp_um, peaks)
    base = _widening(problem, rep.base_fit.prediction.disp_um, peaks)
    # measured: +2.01 % edge, +3.10 % inner, axial -1.03 %; base model +0.13 / +0.12 %
    assert 1.7 < meas["edge"] < 2.3 and 2.7 < meas["inner"] < 3.5 and meas["axial"] < -0.7
    assert base["edge"] < 0.5 and base["inner"] < 0.5
    # field + widening +1.86-1.92 / +2.86-2.90 %; with the lever (full search) +2.21 / +3.13 %
    for fit in (rep.final_fit, lever.fit):
        v, s = fit.values, fit.sigma
        c = v["transverse_expansion.centre_ratio"]
        # measured 1.93-2.33 (field + widening), 1.21 +- 0.05 (with the lever): the centre band pushes the rows apart
        assert c > 0.8 and c / s["transverse_expansion.centre_ratio"] > 3
        final = _widening(problem, fit.prediction.disp_um, peaks)
        assert abs(final["edge"] - meas["edge"]) < 0.5 and abs(final["inner"] - meas["inner"]) < 0.5, (meas, final)
