"""A tiny analytic stand-in for the network model, to test the fitting machinery alone.

A strip of R × C nodes between two pillars, each row a chain of C − 1 elements. Element
active force F_a = T(t − delay)·A (A per row), tissue row stiffness K = E·A/L, pillars kL, kR
in series; the row shortening follows ΔL = F_a/(K + k_s) through a first-order lag with time
constant τ = γ_total/(K + k_s). Effects (same names/parameters as ``core.model.EFFECTS``)
change activation per element, the delay, the series stiffness, the lag, the transverse
motion, or add a rigid drift. It is not physics-grade — only smooth, with the right
symmetries and degeneracies (e.g. viscosity ≈ drag).
"""

from __future__ import annotations

import numpy as np

from napari_eht_vp.core.fit.problem import Measured, Prediction
from napari_eht_vp.core.twitch import HillTwitch

NULLS = {
    "regional_contractility": {"transverse_gradient": 0.0, "axial_gradient": 0.0},
    "activation_delay": {"slowness_ms_per_mm": 0.0},
    "strain_stiffening": {"beta": 0.0},
    "element_viscosity": {"eta_kPa_s": 0.0},
    "pillar_asymmetry": {"stiffness_ratio_right_left": 1.0},
    "rigid_drift": {"drift_y_um_s": 0.0, "drift_x_um_s": 0.0},
    "anisotropy": {"transverse_ratio": 1.0},
}

SPECS = {
    name: {"parameters": {p: {"null": v, "lower": (0.0 if p in ("beta", "eta_kPa_s") else None), "upper": None}
                          for p, v in params.items()}}
    for name, params in NULLS.items()
}


class StandIn:
    def __init__(self, rows=3, cols=8, length_um=600.0, width_um=150.0, thickness_um=100.0, fps=100.0, n_frames=250):
        self.rows, self.cols = rows, cols
        self.L, self.W, self.h = length_um, width_um, thickness_um
        self.t = np.arange(n_frames) / fps
        xs = np.linspace(0, length_um, cols)
        ys = np.linspace(0, width_um, rows)
        Y, X = np.meshgrid(ys, xs, indexing="ij")
        self.rest = np.column_stack([Y.ravel(), X.ravel()])
        self.row = np.repeat(np.arange(rows), cols)
        self.col = np.tile(np.arange(cols), rows)
        self.xi = 2 * self.col / (cols - 1) - 1
        self.eta = 2 * self.row / max(rows - 1, 1) - 1

    def _eff(self, v, name):
        out = dict(NULLS[name])
        for p in out:
            out[p] = float(v.get(f"{name}.{p}", out[p]))
        return out

    def __call__(self, v) -> Prediction:
        tw = HillTwitch(peak_kPa=v["peak_kPa"], rate_hz=v.get("rate_hz", 1.0), onset_s=v["onset_s"],
                        rise_s=v["rise_s"], rise_hill=v.get("rise_hill", 3.0), decay_s=v["decay_s"],
                        decay_hill=v.get("decay_hill", 5.2))
        reg = self._eff(v, "regional_contractility")
        dl = self._eff(v, "activation_delay")
        st = self._eff(v, "strain_stiffening")
        vi = self._eff(v, "element_viscosity")
        pa = self._eff(v, "pillar_asymmetry")
        dr = self._eff(v, "rigid_drift")
        an = self._eff(v, "anisotropy")
        R, C = self.rows, self.cols
        A = self.W / R * self.h  # µm² per row
        E = v["E_kPa"]
        K = E * 1e-3 * A / self.L
        kL = v["pillar_k_uN_per_um"] / R
        kR = kL * pa["stiffness_ratio_right_left"]
        ks = kL * kR / (kL + kR)
        # elements between columns c and c+1: activation and delay at the element midpoint
        xe = 0.5 * (self.xi.reshape(R, C)[:, 1:] + self.xi.reshape(R, C)[:, :-1])
        ee = 0.5 * (self.eta.reshape(R, C)[:, 1:] + self.eta.reshape(R, C)[:, :-1])
        scale = 1 + reg["transverse_gradient"] * ee + reg["axial_gradient"] * xe  # (R, C-1)
        delay = dl["slowness_ms_per_mm"] * 1e-6 * xe * self.L / 2  # s
        Ta = tw.tension_kPa(self.t[None, None, :] - delay[..., None])  # (R, C-1, T)
        Fa = (Ta * scale[..., None]) * 1e-3 * A
        # quasi-static element shortening in a chain of C-1 springs (stiffness (C-1)K each)
        ke = (C - 1) * K
        Fa_mean = Fa.mean(axis=1)  # (R, T) force the chain transmits without pillars
        dL0 = Fa_mean / (K + ks)
        dL0 = dL0 / (1 + st["beta"] * np.clip(dL0, 0, None) / self.L)  # stiffening
        F = ks * dL0  # tissue force per row
        e_short = (Fa - F[:, None, :]) / ke  # (R, C-1, T) element shortening
        tau = (v["gamma_uN_s_per_um"] * C + vi["eta_kPa_s"] * 1e-3 * A / self.L) / (K + ks)
        dt = self.t[1] - self.t[0]
        a = np.exp(-dt / max(tau, 1e-9))
        e = np.empty_like(e_short)
        acc = np.zeros(e_short.shape[:2])
        for i in range(e_short.shape[-1]):
            acc = a * acc + (1 - a) * e_short[..., i]
            e[..., i] = acc
        dLr = e.sum(axis=1)  # (R, T) row shortening
        dLeft = dLr * kR / (kL + kR)
        cum = np.concatenate([np.zeros((R, 1, e.shape[-1])), np.cumsum(e, axis=1)], axis=1)  # (R, C, T)
        dx = dLeft[:, None, :] - cum
        strain = dLr.mean(axis=0) / self.L
        dy = -0.3 / an["transverse_ratio"] * self.eta.reshape(R, C)[..., None] * strain[None, None, :] * self.W / 2
        dy = np.broadcast_to(dy, dx.shape)
        disp = np.stack([dy, dx], axis=-1).reshape(R * C, -1, 2).transpose(1, 0, 2).copy()
        disp[..., 0] += dr["drift_y_um_s"] * self.t[:, None]
        disp[..., 1] += dr["drift_x_um_s"] * self.t[:, None]
        defl = np.column_stack([dLeft.mean(axis=0) + dr["drift_x_um_s"] * self.t,
                                (dLr - dLeft).mean(axis=0) - dr["drift_x_um_s"] * self.t])
        return Prediction(disp - disp[0], defl - defl[0], None)

    def measured(self, pred: Prediction, k: float, rng, sd=0.05, sf=0.01) -> Measured:
        disp = pred.disp_um + rng.normal(0, sd, pred.disp_um.shape)
        disp -= disp[0]
        pk = np.max(np.abs(pred.deflection_um))
        defl = pred.deflection_um + rng.normal(0, sf * pk, pred.deflection_um.shape)
        return Measured(time_s=self.t.copy(), disp_um=disp, rest_um=self.rest.copy(), row=self.row.copy(),
                        col=self.col.copy(), axis_yx=np.array([0.0, 1.0]), deflection_um=defl,
                        stiffness_uN_per_um=(k, k), reference_frame=0)


TRUE_BASE = dict(E_kPa=8.0, gamma_uN_s_per_um=0.002, peak_kPa=2.0, onset_s=0.15, rise_s=0.06, rise_hill=3.0,
                 decay_s=0.23, decay_hill=5.2, rate_hz=1.0, pillar_k_uN_per_um=2.0)
