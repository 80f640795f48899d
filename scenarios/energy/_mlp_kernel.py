"""Compiled autoregressive rollout of the energy predictor (numba), S iterations in one call.

Why a kernel: the predictor runs at 30 Hz, so one RL step is 30 sequential forward passes of a
[E*N, 11] -> 64 -> 64 -> 32 -> 1 MLP. At E*N = 112 each numpy call costs about as much as its
arithmetic, and a forward pass plus the feature and lag updates is about 15 calls. Here the three
matmuls go to BLAS (``np.dot`` into preallocated buffers) and everything else (features, bias,
ReLU, the last 32 -> 1 layer, clamp, lag shift, battery drain) is fused into loops, so the whole
RL step is one call. ``NumpyPredictor.rollout(..., method="numpy")`` is the reference it is
tested against.

The battery does not influence motion within an RL step (depletion is checked at its end), so the
simulator runs its 30 iterations first and hands the applied commands ``V, W [S, M]`` over.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False, nogil=True)
def rollout(feat, v_cmd, w_cmd, w1, b1, w2, b2, w3, b3, w4, b4, p_min, p_max, off, k, level, use):
    """Advance ``feat`` [M, 11] (float32: v, w, dv, dw, |v|, |w|, 5 lags in mW) through S iterations.

    ``v_cmd, w_cmd`` [S, M] are the applied commands. Each iteration's power P (mW, clamped to
    [p_min, p_max]) becomes the newest lag, and the drained part ``k * max(P - off, 0)`` [M] is
    taken from ``level`` and added to ``use`` (float64, [M]; ``off`` is 0 for the total draw and the
    idle power for the motion draw, see docs/energy.md 4).
    """
    s_len, m = v_cmd.shape
    h1 = np.empty((m, w1.shape[1]), np.float32)
    h2 = np.empty((m, w2.shape[1]), np.float32)
    h3 = np.empty((m, w3.shape[1]), np.float32)
    zero = np.float32(0.0)
    for s in range(s_len):
        for i in range(m):
            v = np.float32(v_cmd[s, i])
            w = np.float32(w_cmd[s, i])
            feat[i, 2] = v - feat[i, 0]
            feat[i, 3] = w - feat[i, 1]
            feat[i, 0] = v
            feat[i, 1] = w
            feat[i, 4] = abs(v)
            feat[i, 5] = abs(w)
        np.dot(feat, w1, h1)
        for i in range(m):
            for j in range(h1.shape[1]):
                h1[i, j] = max(h1[i, j] + b1[j], zero)
        np.dot(h1, w2, h2)
        for i in range(m):
            for j in range(h2.shape[1]):
                h2[i, j] = max(h2[i, j] + b2[j], zero)
        np.dot(h2, w3, h3)
        for i in range(m):
            p = zero
            for j in range(h3.shape[1]):
                p += max(h3[i, j] + b3[j], zero) * w4[j]
            p = min(max(p + b4, p_min), p_max)
            for j in range(feat.shape[1] - 1, 6, -1):
                feat[i, j] = feat[i, j - 1]
            feat[i, 6] = p
            u = k[i] * max(np.float64(p) - off[i], 0.0)
            level[i] -= u
            use[i] += u


@njit(cache=True, fastmath=False, nogil=True)
def clf_rollout(pose, wp, kv, kw, r, l, lim, dt, filter_every, v_out, w_out):
    """The commands the CLF controller issues toward waypoints ``wp`` [M, 2] from ``pose`` [M, 3]
    over S = ``v_out.shape[0]`` iterations: wheel-clipped, recomputed every ``filter_every``
    iterations, integrated by forward Euler without the barrier. Writes ``v_out, w_out`` [S, M].
    The masks' prediction input (``Battery._rollout_use``; its numpy path is the reference)."""
    s_len, m = v_out.shape
    for i in range(m):
        x, y, th = pose[i, 0], pose[i, 1], pose[i, 2]
        v = 0.0
        w = 0.0
        for s in range(s_len):
            if s % filter_every == 0:
                ex, ey = wp[i, 0] - x, wp[i, 1] - y
                c, sn = np.cos(th), np.sin(th)
                vc, wc = kv * (c * ex + sn * ey), kw * (c * ey - sn * ex)
                pl = min(max((2 * vc - l * wc) / (2 * r), -lim), lim)
                pr = min(max((2 * vc + l * wc) / (2 * r), -lim), lim)
                v, w = r / 2 * (pl + pr), r / l * (pr - pl)
            v_out[s, i] = v
            w_out[s, i] = w
            x += dt * v * np.cos(th)
            y += dt * v * np.sin(th)
            th += dt * w
            if th > np.pi:
                th -= 2 * np.pi
            elif th < -np.pi:
                th += 2 * np.pi
