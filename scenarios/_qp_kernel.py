"""Compiled fast path of the barrier QP (numba): screen, prune and an exact dual active-set solve,
as scalar code per environment, for the whole batch in one call.

Why a compiled kernel: one RL step is 30 sequential simulator iterations, and at E = 16 x N = 7
the arrays are so small that numpy's per-call overhead (about 1 us) dominates. ``cbf._filter``
falls back to the numpy path when numba is not importable; both are tested against Clarabel.

Why Goldfarb-Idnani (dual active set) rather than the numpy path's primal-dual iteration: in a
crowded scene (N = 14 robots driving into one wall) the active rows are many (about 26 for 28
variables) and nearly dependent; the primal-dual iteration then cycled or met a singular system
on 4-6% of the QPs, Clarabel answered them and a step cost 46x a random-action step. The dual
method adds one violated row at a time, keeps the active rows linearly independent (a dependent
row first drops the row whose multiplier reaches zero), and its dual objective increases
strictly, so it terminates. Its start is the previous iteration's active set (a warm start within
one RL step; the arrays that carry it are never part of the environment's state, so resumes stay
bitwise): the active rows that are still relevant and independent are made equalities, rows with
negative multipliers are dropped, and usually nothing is left to do. The Cholesky factor of the
active rows' Gram matrix is extended by one row per added row and rebuilt after a drop. The final
multipliers are recomputed from the final active set's equations (a polish), and the answer is
verified against every row, as before.

Row k of the QP acts on at most two robots: ``A_k u = g_k . (u_i - u_j)`` for a pair row
(``g_k = -2 (x_i - x_j)``) and ``A_k u = g_k . u_i`` for a wall row (``g_k`` a signed unit vector),
so the Gram matrix is ``Q_kl = (g_k . g_l) * ([i_k=i_l] - [i_k=j_l] - [j_k=i_l] + [j_k=j_l])``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

FAILED = 255  # the caller must answer this environment (Clarabel, then brake)
_DEP_TOL = 1e-10  # a row whose component outside the active rows' span is below this (relative,
#                   squared) counts as linearly dependent on them
_ADD_TOL = 1e-12  # a row violated by more than this (m/s, after scaling by its norm) is added


@njit(cache=True, inline="always")
def _gram(k, l, ri, rj, gx, gy):
    """Q_kl = A_k A_l^T. Written without branches (selects only): with branches it was ten times
    slower, the comparisons being unpredictable in a pile-up."""
    a, b, c, d = ri[k], rj[k], ri[l], rj[l]
    s = ((1.0 if a == c else 0.0) - (1.0 if a == d else 0.0) - (1.0 if b == c else 0.0)
         + (1.0 if (b == d and b >= 0) else 0.0))
    return s * (gx[k] * gx[l] + gy[k] * gy[l])


@njit(cache=True, inline="always")
def _row_dot(q, ux, uy, ri, rj, gx, gy):
    """A_q u for row q."""
    i = ri[q]
    if rj[q] >= 0:
        j = rj[q]
        return gx[q] * (ux[i] - ux[j]) + gy[q] * (uy[i] - uy[j])
    return gx[q] * ux[i] + gy[q] * uy[i]


@njit(cache=True, inline="always")
def _row_axpy(q, t, ux, uy, ri, rj, gx, gy):
    """u -= t A_q^T (the primal move of a multiplier increase t on row q)."""
    i = ri[q]
    ux[i] -= t * gx[q]
    uy[i] -= t * gy[q]
    if rj[q] >= 0:
        j = rj[q]
        ux[j] += t * gx[q]
        uy[j] += t * gy[q]


@njit(cache=True, inline="always")
def _forward(chol, w, y, na):
    """y = L^-1 w for the lower-triangular L = chol[:na, :na].

    Four partial sums per row: the strict-order dot product is bound by the add latency, and this
    is where a warm-started pile-up spends most of its time (rebuilding the factor of ~26 rows)."""
    for i in range(na):
        s0 = s1 = s2 = s3 = 0.0
        p = 0
        while p + 4 <= i:
            s0 += chol[i, p] * y[p]
            s1 += chol[i, p + 1] * y[p + 1]
            s2 += chol[i, p + 2] * y[p + 2]
            s3 += chol[i, p + 3] * y[p + 3]
            p += 4
        while p < i:
            s0 += chol[i, p] * y[p]
            p += 1
        y[i] = (w[i] - ((s0 + s1) + (s2 + s3))) / chol[i, i]


@njit(cache=True, inline="always")
def _backward(chol, y, r, na):
    """r = L^-T y."""
    for i in range(na - 1, -1, -1):
        s = y[i]
        for p in range(i + 1, na):
            s -= chol[p, i] * r[p]
        r[i] = s / chol[i, i]


@njit(cache=True, inline="always")
def _append(chol, na, rows, q, ri, rj, gx, gy, w, y):
    """Try to append row q to the Cholesky factor of the active rows' Gram matrix.

    Leaves y = L^-1 A_A A_q^T in ``y`` and returns d2 = |A_q|^2 - |y|^2, the squared norm of A_q's
    component orthogonal to the active rows (the caller decides whether that is independent)."""
    for a in range(na):
        w[a] = _gram(rows[a], q, ri, rj, gx, gy)
    _forward(chol, w, y, na)
    d2 = _gram(q, q, ri, rj, gx, gy)
    for a in range(na):
        d2 -= y[a] * y[a]
    return d2


@njit(cache=True)
def _refactor(chol, na, rows, ri, rj, gx, gy, w, y):
    """Rebuild the Cholesky factor of the first na active rows (after a row was dropped)."""
    for a in range(na):
        d2 = _append(chol, a, rows, rows[a], ri, rj, gx, gy, w, y)
        if d2 <= 0.0:
            return False
        for p in range(a):
            chol[a, p] = y[p]
        chol[a, a] = np.sqrt(d2)
    return True


@njit(cache=True, inline="always")
def _drop(k, na, rows, lam, chol, ri, rj, gx, gy, w, y):
    """Remove active row k of na (rows and multipliers shift up) and refactor the na - 1 left."""
    for a in range(k, na - 1):
        rows[a] = rows[a + 1]
        lam[a] = lam[a + 1]
    return _refactor(chol, na - 1, rows, ri, rj, gx, gy, w, y)


@njit(cache=True)
def filter_batch(px, py, ux, uy, r_s, gamma, lim, x_min, x_max, y_min, y_max, bgain, boundary,
                 out_x, out_y, status, warm, fixed):
    """Filter every environment of the batch. Arrays [B, N]; writes out_x, out_y, status [B].

    ``warm`` [B, M] (uint8, M = rows per env) holds the active rows of the previous call and is
    overwritten with this call's; it only changes how fast the exact answer is found.

    ``fixed`` [B, N] (bool) marks robots held still: their velocity is 0 (an infinite weight on
    their deviation), so a pair row with one fixed robot acts on the other alone
    (``g . (u_i - 0)``, a wall-like row) and their own wall rows and fixed-fixed pair rows are
    empty (0 <= 0: neither robot can act on them). The QP is then the projection onto the same polyhedron with u_fixed = 0:
    teammates go around a held robot instead of pushing it (docs/energy.md 6)."""
    bsz, n = px.shape
    p_cnt = n * (n - 1) // 2
    m = p_cnt + (4 * n if boundary else 0)
    ri = np.empty(m, np.int64)
    rj = np.empty(m, np.int64)
    gx = np.empty(m)
    gy = np.empty(m)
    bb = np.empty(m)
    cc = np.empty(m)
    nrm2 = np.empty(m)
    rel = np.empty(m, np.int64)
    isact = np.zeros(m, np.bool_)
    rows = np.empty(m, np.int64)  # active rows (row ids), in factor order
    lam = np.empty(m)  # their multipliers
    chol = np.empty((m, m))
    w = np.empty(m)
    y = np.empty(m)
    r = np.empty(m)
    vx = np.empty(n)
    vy = np.empty(n)
    wx = np.empty(n)
    wy = np.empty(n)
    half = r_s / 2.0
    gw = bgain * gamma
    for e in range(bsz):
        # 1. rescale nominal commands to |u_i| <= lim
        for i in range(n):
            a, b = ux[e, i], uy[e, i]
            nn = np.sqrt(a * a + b * b)
            sc = lim / nn if nn > lim else 1.0
            vx[i] = 0.0 if fixed[e, i] else a * sc
            vy[i] = 0.0 if fixed[e, i] else b * sc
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
                if fixed[e, i] and fixed[e, j]:  # nothing either can do: an empty row, 0 <= 0
                    gx[k], gy[k], rj[k], bb[k] = 0.0, 0.0, -1, 0.0
                elif fixed[e, j]:
                    rj[k] = -1
                elif fixed[e, i]:  # g . (0 - u_j) = (-g) . u_j
                    ri[k], rj[k], gx[k], gy[k] = j, -1, 2.0 * ex, 2.0 * ey
                cc[k] = _row_dot(k, vx, vy, ri, rj, gx, gy) - bb[k]
                k += 1
        if boundary:
            for i in range(n):
                dists = ((y_max - half) - py[e, i], py[e, i] - (y_min + half),
                         (x_max - half) - px[e, i], px[e, i] - (x_min + half))
                for wall in range(4):
                    d = dists[wall]
                    ri[k], rj[k] = i, -1
                    gx[k] = 1.0 if wall == 2 else (-1.0 if wall == 3 else 0.0)
                    gy[k] = 1.0 if wall == 0 else (-1.0 if wall == 1 else 0.0)
                    if fixed[e, i]:  # a held robot's own walls: empty rows
                        gx[k] = gy[k] = 0.0
                    bb[k] = 0.0 if fixed[e, i] else gw * d * d * d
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
            for q in range(m):
                warm[e, q] = 0
            status[e] = 0
            continue
        # 3. prune rows that cannot be active (|u*| <= |u_hat| when 0 is feasible)
        radius = 0.0
        for i in range(n):
            radius += vx[i] * vx[i] + vy[i] * vy[i]
        radius = np.sqrt(radius)
        nrel = 0
        for q in range(m):
            nrm2[q] = (gx[q] * gx[q] + gy[q] * gy[q]) * (2.0 if rj[q] >= 0 else 1.0)
            if (not safe) or bb[q] <= radius * np.sqrt(nrm2[q]) * (1.0 + 1e-9) + 1e-12:
                rel[nrel] = q
                nrel += 1
        # 4. Goldfarb-Idnani dual active set, warm-started: the previous call's active rows that
        #    are still relevant and independent become equalities; negative multipliers are dropped.
        na = 0
        ok = True
        for t in range(nrel):
            q = rel[t]
            if warm[e, q]:
                d2 = _append(chol, na, rows, q, ri, rj, gx, gy, w, y)
                if d2 > _DEP_TOL * nrm2[q]:
                    for p in range(na):
                        chol[na, p] = y[p]
                    chol[na, na] = np.sqrt(d2)
                    rows[na] = q
                    na += 1
        while na > 0:
            for a in range(na):
                w[a] = cc[rows[a]]
            _forward(chol, w, y, na)
            _backward(chol, y, lam, na)
            worst, wi = 0.0, -1
            for a in range(na):
                if lam[a] < worst:
                    worst, wi = lam[a], a
            if wi < 0:
                break
            ok = _drop(wi, na, rows, lam, chol, ri, rj, gx, gy, w, y)
            na -= 1
            if not ok:
                break
        for i in range(n):
            wx[i], wy[i] = vx[i], vy[i]
        for a in range(na):
            isact[rows[a]] = True
            _row_axpy(rows[a], lam[a], wx, wy, ri, rj, gx, gy)
        converged = False
        steps = 0
        while ok and steps < 4 * nrel + 20:
            # the most violated relevant row, scaled by its norm
            best, qp = _ADD_TOL, -1
            for t in range(nrel):
                q = rel[t]
                if not isact[q]:
                    s = _row_dot(q, wx, wy, ri, rj, gx, gy) - bb[q]
                    if s > best * np.sqrt(nrm2[q]):
                        best, qp = s / np.sqrt(nrm2[q]), q
            if qp < 0:
                converged = True
                break
            lam_p = 0.0
            while steps < 4 * nrel + 20:  # raise row qp's multiplier until it is tight
                steps += 1
                d2 = _append(chol, na, rows, qp, ri, rj, gx, gy, w, y)
                _backward(chol, y, r, na)  # r = G_A^-1 A_A A_qp^T: how active multipliers move
                dependent = d2 <= _DEP_TOL * nrm2[qp]
                t_full = np.inf if dependent else (_row_dot(qp, wx, wy, ri, rj, gx, gy) - bb[qp]) / d2
                t_part, kb = np.inf, -1
                for a in range(na):
                    if r[a] > 1e-14 and lam[a] / r[a] < t_part:
                        t_part, kb = lam[a] / r[a], a
                if dependent and kb < 0:
                    ok = False  # infeasible (or numerically so): Clarabel decides
                    break
                step = min(t_full, t_part)
                if not dependent:  # u -= step * (A_qp^T - A_A^T r)
                    _row_axpy(qp, step, wx, wy, ri, rj, gx, gy)
                    for a in range(na):
                        _row_axpy(rows[a], -step * r[a], wx, wy, ri, rj, gx, gy)
                for a in range(na):
                    lam[a] -= step * r[a]
                lam_p += step
                if t_full <= t_part:  # row qp becomes active
                    for p in range(na):
                        chol[na, p] = y[p]
                    chol[na, na] = np.sqrt(d2)
                    rows[na] = qp
                    lam[na] = lam_p
                    isact[qp] = True
                    na += 1
                    break
                isact[rows[kb]] = False  # a blocking row's multiplier reached 0: drop it
                ok = _drop(kb, na, rows, lam, chol, ri, rj, gx, gy, w, y)
                na -= 1
                if not ok:
                    break
        for q in range(m):
            warm[e, q] = 0
        for a in range(na):
            isact[rows[a]] = False
            warm[e, rows[a]] = 1
        if not (ok and converged):
            status[e] = FAILED
            continue
        # 5. polish: the multipliers of the final active set from its equations, u = u_hat - A^T lambda
        #    (already so when the warm start was the answer)
        if steps > 0:
            for a in range(na):
                w[a] = cc[rows[a]]
            _forward(chol, w, y, na)
            _backward(chol, y, lam, na)
            for i in range(n):
                wx[i], wy[i] = vx[i], vy[i]
            for a in range(na):
                _row_axpy(rows[a], lam[a], wx, wy, ri, rj, gx, gy)
        for a in range(na):
            if lam[a] < -1e-10:
                ok = False
        for i in range(n):
            out_x[e, i], out_y[e, i] = wx[i], wy[i]
        # 6. verify against every row (the pruned ones too)
        for q in range(m):
            if _row_dot(q, out_x[e], out_y[e], ri, rj, gx, gy) - bb[q] > 1e-9:
                ok = False
        status[e] = 1 if ok else FAILED
