"""Helpers shared by the model tests (a uniquely named module, so it never clashes with other
test folders' ``conftest`` modules)."""

import numpy as np


class ConstantTension:
    """Active tension that is constant (kPa) for t >= onset_s; a plain tension source."""

    def __init__(self, tension_kPa=1.0, onset_s=0.0):
        self.value = float(tension_kPa)
        self.onset_s = float(onset_s)

    def tension_kPa(self, t_s, delay_s=0.0):
        t = np.asarray(t_s, float) - np.asarray(delay_s, float)
        return np.where(t >= self.onset_s, self.value, 0.0)
