"""Compiled autoregressive rollout of the energy predictor (numba), S iterations in one call.

Why a kernel: the predictor runs at 30 Hz, so one RL step is 30 sequential forward passes of a
[E*N, 11] -> 64 -> 64 -> 32 -> 1 MLP. At E*N = 112 each numpy call costs about as much as its
arithmetic, and a forward pass plus the feature and lag updates is about 15 calls. Here the whole
RL step is one call. ``NumpyPredictor.rollout(..., method="numpy")`` is the reference it is
tested against.

Why the matmuls are loops and not BLAS: a row's result must not depend on how many other rows
share the call, or batched environments would differ from separate runs. OpenBLAS picks its
blocking and micro-kernels by the matrix shape and by the CPU (on an AMD EPYC without AVX-512 a
row of a 112-row block differed from the same row alone by one float32 ulp), so ``dense_relu``
computes every output as ``sum_k x[i, k] * w[k, j]`` in increasing k, with separate multiplies
and adds (``fastmath=False``: no reassociation, no fused multiply-add). The result is then a
function of the row alone, on every x86 or ARM CPU that rounds IEEE float32 (docs/scenarios.md,
"What is bitwise"). Four rows share each pass over the weights, which keeps it within about
the BLAS time at these sizes (docs/performance.md). ``blas=True`` keeps the BLAS matmuls, for
the side-by-side benchmark (``energy_method="blas"``).

The battery does not influence motion within an RL step (depletion is checked at its end), so the
simulator runs its 30 iterations first and hands the applied commands ``V, W [S, M]`` over.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False, nogil=True)
def dense_relu(x, w, b, out):
    """``out [M, n] = max(x [M, k] @ w [k, n] + b, 0)`` in a fixed order per row (see the module
    docstring): each sum runs over k in increasing order, four rows at a time."""
    m, kk = x.shape
    n = w.shape[1]
    zero = np.float32(0.0)
    acc = np.empty((4, n), np.float32)
    for i in range(0, m, 4):
        r = min(4, m - i)
        if r == 4:
            for j in range(n):
                acc[0, j] = zero
                acc[1, j] = zero
                acc[2, j] = zero
                acc[3, j] = zero
            for k in range(kk):
                a0, a1, a2, a3 = x[i, k], x[i + 1, k], x[i + 2, k], x[i + 3, k]
                for j in range(n):
                    wk = w[k, j]
                    acc[0, j] += a0 * wk
                    acc[1, j] += a1 * wk
                    acc[2, j] += a2 * wk
                    acc[3, j] += a3 * wk
        else:  # the last rows: the same sums, one row at a time
            for q in range(r):
                for j in range(n):
                    acc[q, j] = zero
                for k in range(kk):
                    a = x[i + q, k]
                    for j in range(n):
                        acc[q, j] += a * w[k, j]
        for q in range(r):
            for j in range(n):
                out[i + q, j] = max(acc[q, j] + b[j], zero)


@njit(cache=True, fastmath=False, nogil=True)
def _layer(x, w, b, out, blas):
    if blas:
        np.dot(x, w, out)
        zero = np.float32(0.0)
        for i in range(out.shape[0]):
            for j in range(out.shape[1]):
                out[i, j] = max(out[i, j] + b[j], zero)
    else:
        dense_relu(x, w, b, out)


@njit(cache=True, fastmath=False, nogil=True)
def _head(h3, w4, b4, p_min, p_max, i):
    """The output layer of row ``i``: h3 . w4 + b4 (in increasing j), clamped to [p_min, p_max] mW."""
    p = np.float32(0.0)
    for j in range(h3.shape[1]):
        p += h3[i, j] * w4[j]
    return min(max(p + b4, p_min), p_max)


@njit(cache=True, fastmath=False, nogil=True)
def forward(x, w1, b1, w2, b2, w3, b3, w4, b4, p_min, p_max, out):
    """One forward pass, ``x`` float32 [M, 11] -> ``out`` [M] (mW), row by row in a fixed order."""
    m = x.shape[0]
    h1 = np.empty((m, w1.shape[1]), np.float32)
    h2 = np.empty((m, w2.shape[1]), np.float32)
    h3 = np.empty((m, w3.shape[1]), np.float32)
    dense_relu(x, w1, b1, h1)
    dense_relu(h1, w2, b2, h2)
    dense_relu(h2, w3, b3, h3)
    for i in range(m):
        out[i] = _head(h3, w4, b4, p_min, p_max, i)


@njit(cache=True, fastmath=False, nogil=True)
def rollout(feat, v_cmd, w_cmd, w1, b1, w2, b2, w3, b3, w4, b4, p_min, p_max, off, k, level, use, blas=False):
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
        _layer(feat, w1, b1, h1, blas)
        _layer(h1, w2, b2, h2, blas)
        _layer(h2, w3, b3, h3, blas)
        for i in range(m):
            p = _head(h3, w4, b4, p_min, p_max, i)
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
