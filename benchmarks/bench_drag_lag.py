"""How much the default drag γ delays and lowers the pillar force (plain script, not a test).

    python benchmarks/bench_drag_lag.py

A 5 × 20 network over a 1000 × 300 µm strip, the default twitch and parameters, simulated
with the default γ (``ModelParams.gamma_uN_s_per_um``) and with γ = 1e-7 µN·s/µm
(quasi-static); prints the force peaks, the lag of the peak and its ratio to the quasi-static
one. The figures are in docs/model.md.
"""

from __future__ import annotations

import numpy as np

from napari_eht_vp.core.model import ModelParams, Network, simulate


def main():
    net = Network.rectangular(5, 20, 1000.0, 300.0)
    t = np.arange(0.0, 1.0, 0.001)
    gamma = ModelParams().gamma_uN_s_per_um
    peaks = {}
    for g in (gamma, 1e-7):
        f = np.asarray(simulate(net, ModelParams(gamma_uN_s_per_um=g), t).force_uN)
        i = int(np.argmax(f))
        peaks[g] = (float(f[i]), float(t[i]))
        print(f"γ = {g:g} µN·s/µm: force peak {f[i]:.3f} µN at {t[i] * 1e3:.0f} ms")
    (fd, td), (fq, tq) = peaks[gamma], peaks[1e-7]
    print(f"default γ: peak {1e3 * (td - tq):.0f} ms later, {100 * fd / fq:.1f} % of the quasi-static peak")


if __name__ == "__main__":
    main()
