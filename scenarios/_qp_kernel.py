"""Compiled fast path of the barrier QP (numba): the same screen / prune / active-set method as the
vectorised numpy path in ``cbf.py``, as scalar code per environment.

Why a compiled kernel: one RL step is 30 sequential simulator iterations, and at E = 16 x N = 7
the arrays are so small that numpy's per-call overhead (about 1 us) dominates; the numpy path
needs about 60 calls per iteration when some environment has an active pair constraint. The
kernel does the whole batch in one call. ``cbf._filter`` falls back to the numpy path when numba
is not importable, and both are tested against Clarabel.

Row k of the QP acts on at most two robots: ``A_k u = g_k . (u_i - u_j)`` for a pair row
(``g_k = -2 (x_i - x_j)``) and ``A_k u = g_k . u_i`` for a wall row (``g_k`` a signed unit vector),
so the Gram matrix is ``Q_kl = (g_k . g_l) * ([i_k=i_l] - [i_k=j_l] - [j_k=i_l] + [j_k=j_l])``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

FAILED = 255  # the caller must answer this environment (Clarabel, then brake)


@njit(cache=True, inline="always")
def _gram(k, l, ri, rj, gx, gy):
    s = 0.0
    if ri[k] == ri[l]:
        s += 1.0
    if rj[l] >= 0 and ri[k] == rj[l]:
        s -= 1.0
    if rj[k] >= 0 and rj[k] == ri[l]:
        s -= 1.0
    if rj[k] >= 0 and rj[l] >= 0 and rj[k] == rj[l]:
        s += 1.0
    if s == 0.0:
        return 0.0
    return s * (gx[k] * gx[l] + gy[k] * gy[l])


@njit(cache=True)
def _solve_spd(a, b, m):
    """Solve a[:m,:m] x = b[:m] in place by Cholesky; returns False if not positive definite."""
    for j in range(m):
        d = a[j, j]
        for p in range(j):
            d -= a[j, p] * a[j, p]
        if d <= 1e-300:
            return False
        d = np.sqrt(d)
        a[j, j] = d
        for i in range(j + 1, m):
            s = a[i, j]
            for p in range(j):
                s -= a[i, p] * a[j, p]
            a[i, j] = s / d
    for i in range(m):  # forward: L y = b
        s = b[i]
        for p in range(i):
            s -= a[i, p] * b[p]
        b[i] = s / a[i, i]
    for i in range(m - 1, -1, -1):  # backward: L^T x = y
        s = b[i]
        for p in range(i + 1, m):
            s -= a[p, i] * b[p]
        b[i] = s / a[i, i]
    return True


@njit(cache=True)
def filter_batch(px, py, ux, uy, r_s, gamma, lim, x_min, x_max, y_min, y_max, bgain, boundary,
                 out_x, out_y, status):
    """Filter every environment of the batch. All arrays [B, N]; writes out_x, out_y, status [B]."""
    bsz, n = px.shape
    p_cnt = n * (n - 1) // 2
    m = p_cnt + (4 * n if boundary else 0)
    ri = np.empty(m, np.int64)
    rj = np.empty(m, np.int64)
    gx = np.empty(m)
    gy = np.empty(m)
    bb = np.empty(m)
    cc = np.empty(m)
    rel = np.empty(m, np.int64)
    act = np.empty(m, np.bool_)
    new_act = np.empty(m, np.bool_)
    lam = np.zeros(m)
    qa = np.empty((m, m))
    rhs = np.empty(m)
    idx = np.empty(m, np.int64)
    vx = np.empty(n)
    vy = np.empty(n)
    half = r_s / 2.0
    gw = bgain * gamma
    for e in range(bsz):
        # 1. rescale nominal commands to |u_i| <= lim
        for i in range(n):
            a, b = ux[e, i], uy[e, i]
            nn = np.sqrt(a * a + b * b)
            sc = lim / nn if nn > lim else 1.0
            vx[i] = a * sc
            vy[i] = b * sc
        # 2. rows and the screen
        k = 0
        viol = False
        safe = True
        for i in range(n - 1):
            for j in range(i + 1, n):
                ex, ey = px[e, i] - px[e, j], py[e, i] - py[e, j]
                h = ex * ex + ey * ey - r_s * r_s
                ri[k], rj[k], gx[k], gy[k] = i, j, -2.0 * ex, -2.0 * ey
                bb[k] = gamma * h * h * h
                cc[k] = gx[k] * (vx[i] - vx[j]) + gy[k] * (vy[i] - vy[j]) - bb[k]
                k += 1
        if boundary:
            for i in range(n):
                dists = ((y_max - half) - py[e, i], py[e, i] - (y_min + half),
                         (x_max - half) - px[e, i], px[e, i] - (x_min + half))
                for w in range(4):
                    d = dists[w]
                    ri[k], rj[k] = i, -1
                    gx[k] = 1.0 if w == 2 else (-1.0 if w == 3 else 0.0)
                    gy[k] = 1.0 if w == 0 else (-1.0 if w == 1 else 0.0)
                    bb[k] = gw * d * d * d
                    cc[k] = gx[k] * vx[i] + gy[k] * vy[i] - bb[k]
                    k += 1
        for q in range(m):
            if cc[q] > 0.0:
                viol = True
            if bb[q] < 0.0:
                safe = False
        if not viol:
            for i in range(n):
                out_x[e, i], out_y[e, i] = vx[i], vy[i]
            status[e] = 0
            continue
        # 3. prune rows that cannot be active (|u*| <= |u_hat| when 0 is feasible)
        radius = 0.0
        for i in range(n):
            radius += vx[i] * vx[i] + vy[i] * vy[i]
        radius = np.sqrt(radius)
        nrel = 0
        for q in range(m):
            norm = np.sqrt(gx[q] * gx[q] + gy[q] * gy[q]) * (1.4142135623730951 if rj[q] >= 0 else 1.0)
            if (not safe) or bb[q] <= radius * norm * (1.0 + 1e-9) + 1e-12:
                rel[nrel] = q
                nrel += 1
        # 4. primal-dual active set on the relevant rows
        for t in range(nrel):
            q = rel[t]
            act[t] = cc[q] > 0.0
            lam[t] = 0.0
        converged = False
        ok = True
        for _ in range(50):
            na = 0
            for t in range(nrel):
                if act[t]:
                    idx[na] = t
                    na += 1
            for a_ in range(na):
                qa_row = rel[idx[a_]]
                rhs[a_] = cc[qa_row]
                for b_ in range(a_ + 1):
                    qa[a_, b_] = _gram(qa_row, rel[idx[b_]], ri, rj, gx, gy)
                    qa[b_, a_] = qa[a_, b_]
                qa[a_, a_] += 1e-13  # same negligible ridge as the numpy path (dependent rows)
            if not _solve_spd(qa, rhs, na):
                ok = False
                break
            for t in range(nrel):
                lam[t] = 0.0
            for a_ in range(na):
                lam[idx[a_]] = rhs[a_]
            same = True
            for t in range(nrel):
                s = cc[rel[t]]
                for a_ in range(na):
                    s -= _gram(rel[t], rel[idx[a_]], ri, rj, gx, gy) * rhs[a_]
                new_act[t] = lam[t] + s > 1e-12
                if new_act[t] != act[t]:
                    same = False
            if same:
                converged = True
                break
            for t in range(nrel):
                act[t] = new_act[t]
        if not (ok and converged):
            status[e] = FAILED
            continue
        # 5. u = u_hat - A^T lambda, then verify (all rows if the pruning argument does not apply)
        for i in range(n):
            out_x[e, i], out_y[e, i] = vx[i], vy[i]
        for t in range(nrel):
            lt = lam[t]
            if lt < -1e-10:
                ok = False
            if lt != 0.0:
                q = rel[t]
                out_x[e, ri[q]] -= lt * gx[q]
                out_y[e, ri[q]] -= lt * gy[q]
                if rj[q] >= 0:
                    out_x[e, rj[q]] += lt * gx[q]
                    out_y[e, rj[q]] += lt * gy[q]
        for q in range(m):
            if rj[q] >= 0:
                lhs = gx[q] * (out_x[e, ri[q]] - out_x[e, rj[q]]) + gy[q] * (out_y[e, ri[q]] - out_y[e, rj[q]])
            else:
                lhs = gx[q] * out_x[e, ri[q]] + gy[q] * out_y[e, ri[q]]
            if lhs - bb[q] > 1e-9:
                ok = False
        status[e] = 1 if ok else FAILED
