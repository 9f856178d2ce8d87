"""Synthetic run folders for the loop tests: the network model + an effect + noise.

Ground truth is simulated on a *finer* grid than the fitted one (the fit subsamples the
tracks to at most 5 × 15) and optionally with a different twitch shape family member, so the
tests are not an inverse crime.
"""

from __future__ import annotations

import numpy as np

from napari_eht_vp.core.model import ModelParams, Network, simulate
from napari_eht_vp.core.rundir import ForceTrace, RunData, make_summary
from napari_eht_vp.core.twitch import HillTwitch

PIXEL_UM = 2.0


class GammaTwitch:
    """Periodic shifted-gamma twitch a·s^(k−1)·e^(−s/θ) (peak ``peak_kPa``): a different curve
    family from the fitted Hill twitch (the hiMCES-like shape of DESIGN.md §5)."""

    def __init__(self, peak_kPa=2.0, rate_hz=1.0, onset_s=0.12, k=4.0, theta_s=0.045):
        self.peak_kPa, self.rate_hz, self.onset_s, self.k, self.theta = peak_kPa, rate_hz, onset_s, k, theta_s
        self._s_peak = (k - 1) * theta_s

    def _shape(self, s):
        s = np.clip(s, 0.0, None)
        x = s / self._s_peak
        return np.where(s > 0, x ** (self.k - 1) * np.exp(-(self.k - 1) * (x - 1)), 0.0)

    def tension_kPa(self, t_s, delay_s=0.0):
        t = np.asarray(t_s, float) - np.asarray(delay_s, float)
        out = np.zeros(np.shape(t))
        t_end = float(np.max(t)) if np.size(t) else 0.0
        n = int(np.floor((t_end - self.onset_s) * self.rate_hz)) + 1
        for i in range(max(n, 0)):
            out = out + self._shape(t - self.onset_s - i / self.rate_hz)
        return self.peak_kPa * out
K_PILLAR = 2.0


def make_run(effects=None, seed=0, rows=9, cols=29, length_um=600.0, width_um=160.0, fps=100.0,
             duration_s=2.6, sd_um=0.1, force_rel=0.015, peak_kPa=2.0, E_kPa=8.0, gamma=0.004,
             rate_hz=1.0, twitch=None, k=K_PILLAR, path="synthetic", **model_kw) -> tuple[RunData, dict]:
    """(RunData, truth) of a simulated recording with Gaussian noise on positions and force.

    ``twitch="gamma"`` uses :class:`GammaTwitch` (not a Hill curve); the truth is integrated with
    a 2 ms step (the fit uses the 10 ms output interval).
    """
    if twitch == "gamma":
        twitch = GammaTwitch(peak_kPa=peak_kPa, rate_hz=rate_hz)
        model_kw.setdefault("max_dt_s", 0.002)
    rng = np.random.default_rng(seed)
    net = Network.rectangular(rows, cols, length_um, width_um, origin_yx_um=(100.0, 100.0))
    tw = twitch or HillTwitch.from_metrics(time_to_peak_s=0.14, rt50_s=0.12, rt90_s=0.25,
                                           peak_kPa=peak_kPa, rate_hz=rate_hz, onset_s=0.12)
    params = ModelParams(E_kPa=E_kPa, gamma_uN_s_per_um=gamma, pillar_k_uN_per_um=k, twitch=tw,
                         effects=effects or {}, **model_kw)
    t = np.arange(int(round(duration_s * fps))) / fps
    sim = simulate(net, params, t)
    tracks = sim.to_tracks(PIXEL_UM, fps)
    noise_px = rng.normal(0.0, sd_um / PIXEL_UM, tracks.positions_px.shape)
    noise_px[0] = 0.0  # VPs are seeded at their reference-frame positions: no error there
    tracks.positions_px = tracks.positions_px + noise_px
    f = sim.to_force()
    amp = float(np.max(np.abs(sim.force_uN)))
    dl = f.deflection_left_um + rng.normal(0.0, force_rel * amp / k, t.size)
    dr = f.deflection_right_um + rng.normal(0.0, force_rel * amp / k, t.size)
    dl, dr = dl - dl[0], dr - dr[0]
    force = ForceTrace(time_s=t, deflection_left_um=dl, deflection_right_um=dr,
                       stiffness_left_uN_per_um=k, stiffness_right_uN_per_um=k)
    pillars = {"left": [list(net.pillar_left_um / PIXEL_UM)], "right": [list(net.pillar_right_um / PIXEL_UM)]}
    summary = make_summary("test", fps=fps, pixel_size_um=PIXEL_UM, axis_yx=[0.0, 1.0], reference_frame=0,
                           pillars=pillars, pillar_stiffness_uN_per_um=k)
    truth = {"params": params, "sim": sim}
    return RunData(path=path, tracks=tracks, force=force, summary=summary), truth
