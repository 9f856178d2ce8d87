"""Synthetic image pairs with exact ground-truth motion for the flow tests.

The texture is a band-limited random sum of plane waves, evaluated analytically at any
(sub-pixel) coordinate, so warped frames carry no interpolation error: the target frame is
I1(q) = f(q − u(p)) with q = p + u(p) solved for p by fixed-point iteration.
"""

from __future__ import annotations

import numpy as np
import pytest


class Texture:
    def __init__(self, seed=0, n_waves=60, min_wavelength_px=5.0, max_wavelength_px=40.0):
        rng = np.random.default_rng(seed)
        lam = np.exp(rng.uniform(np.log(min_wavelength_px), np.log(max_wavelength_px), n_waves))
        ang = rng.uniform(0, np.pi, n_waves)
        k = 2 * np.pi / lam
        self.ky = k * np.sin(ang)
        self.kx = k * np.cos(ang)
        self.phase = rng.uniform(0, 2 * np.pi, n_waves)
        self.amp = rng.uniform(0.5, 1.0, n_waves)

    def __call__(self, y, x):
        y = np.asarray(y, float)[..., None]
        x = np.asarray(x, float)[..., None]
        return (self.amp * np.cos(self.ky * y + self.kx * x + self.phase)).sum(-1)


def bump_motion(shape, peak_px, center=None, sigma=None, direction=(0.3, 1.0), shift=(0.0, 0.0)):
    """Smooth displacement field u(y, x) -> (dy, dx): a Gaussian bump plus a translation."""
    H, W = shape
    cy, cx = center if center is not None else (H / 2, W / 2)
    sy, sx = sigma if sigma is not None else (H / 3, W / 4)
    d = np.asarray(direction, float)
    d = d / np.hypot(*d)

    def u(y, x):
        g = peak_px * np.exp(-0.5 * (((y - cy) / sy) ** 2 + ((x - cx) / sx) ** 2))
        return g * d[0] + shift[0], g * d[1] + shift[1]

    return u


def contraction_motion(shape, peak_px):
    """EHT-like contraction: axial displacement −A·sin(0.8π s)(1 − 0.3 η²) (s, η ∈ [−1, 1] along
    x and y from the centre: ends move inward by up to A px) and a transverse narrowing of
    0.15·A px; strains up to ~2.5·A/W."""
    H, W = shape

    def u(y, x):
        s = (x - W / 2) / (W / 2)
        eta = (y - H / 2) / (H / 2)
        dy = -0.15 * peak_px * eta * np.cos(np.pi * s / 2)
        dx = -peak_px * np.sin(0.8 * np.pi * s) * (1 - 0.3 * eta ** 2)
        return dy, dx

    return u


def render(texture, shape, motion=None, noise=0.0, rng=None, offset=50.0, gain=40.0):
    """Frame of ``texture`` displaced by ``motion`` (forward displacement of reference points)."""
    H, W = shape
    qy, qx = np.mgrid[0:H, 0:W].astype(float)
    py, px = qy.copy(), qx.copy()
    if motion is not None:
        for _ in range(60):
            dy, dx = motion(py, px)
            ny, nx = qy - dy, qx - dx
            done = max(np.abs(ny - py).max(), np.abs(nx - px).max()) < 1e-9
            py, px = ny, nx
            if done:
                break
    img = offset + gain * texture(py, px) / 6.0
    if noise > 0:
        img = img + (rng or np.random.default_rng(1)).normal(0, noise, img.shape)
    return img.astype(np.float32)


def true_flow(motion, shape):
    H, W = shape
    y, x = np.mgrid[0:H, 0:W].astype(float)
    dy, dx = motion(y, x)
    return np.stack(np.broadcast_arrays(dy, dx), -1).astype(np.float32)


def epe_stats(flow, truth, margin=12):
    e = flow[margin:-margin, margin:-margin] - truth[margin:-margin, margin:-margin]
    epe = np.hypot(e[..., 0], e[..., 1])
    return float(np.sqrt((epe ** 2).mean())), float(epe.max())


@pytest.fixture(scope="session")
def texture():
    return Texture(seed=3)


@pytest.fixture(scope="session")
def synth():
    """Namespace with the helpers, for tests."""
    import types
    return types.SimpleNamespace(Texture=Texture, bump_motion=bump_motion, contraction_motion=contraction_motion,
                                 beat_amplitude=beat_amplitude, render_sequence=render_sequence, render=render,
                                 true_flow=true_flow, epe_stats=epe_stats)


def beat_amplitude(n_frames, beat_starts, beat_len, peak_px):
    """Per-frame motion amplitude (px): smooth sin² twitches of ``beat_len`` frames."""
    a = np.zeros(n_frames)
    t = np.arange(n_frames)
    for s in beat_starts:
        ph = (t - s) / beat_len
        inside = (ph >= 0) & (ph <= 1)
        a[inside] += peak_px * np.sin(np.pi * ph[inside]) ** 2
    return a


def render_sequence(texture, shape, amplitudes, noise=0.0, seed=0, motion=None):
    """(T, H, W) float32 frames; frame t displaced by ``motion(shape, amplitudes[t])``
    (default :func:`contraction_motion`)."""
    motion = contraction_motion if motion is None else motion
    rng = np.random.default_rng(seed)
    frames = []
    for a in amplitudes:
        m = motion(shape, float(a)) if a != 0 else None
        frames.append(render(texture, shape, m, noise=noise, rng=rng))
    return np.stack(frames)
