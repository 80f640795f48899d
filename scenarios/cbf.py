"""The single-integrator barrier-certificate QP, solved for a batch of environments at once.

For each environment (batch index ``b``) with N robots at projected positions ``x[b]`` and
nominal SI velocities ``u_hat[b]`` (after rescaling to ``magnitude_limit``) we solve exactly the
Robotarium's ``create_single_integrator_barrier_certificate_with_boundary`` problem::

    min_u  sum_i |u_i - u_hat_i|^2
    s.t.   -2 (x_i - x_j)^T (u_i - u_j) <= gamma * h_ij^3,   h_ij = |x_i - x_j|^2 - r_s^2   (i < j)
           +u_y <= 0.4 gamma (y_max - r_s/2 - y)^3,   -u_y <= 0.4 gamma (y - y_min - r_s/2)^3
           +u_x <= 0.4 gamma (x_max - r_s/2 - x)^3,   -u_x <= 0.4 gamma (x - x_min - r_s/2)^3

The solution is the Euclidean projection of ``u_hat`` onto a polyhedron, which the fast path
exploits in three exact steps (no approximation is made anywhere):

1. *Screen*: an environment whose nominal command satisfies every row is its own optimum.
2. *Prune*: the feasible set contains 0 (whenever the state is safe), and projection onto a
   convex set is non-expansive, so the optimum satisfies ``|u| <= |u_hat|`` (stacked 2N-norm).
   A row with ``b_k > |u_hat| * |A_k|`` therefore cannot be active at the optimum and is dropped.
   In practice only a handful of rows (close pairs, near walls) survive.
3. *Solve* the small remaining QP exactly. The compiled kernel (``_qp_kernel.py``, the default)
   uses the Goldfarb-Idnani dual active-set method, warm-started from the previous simulator
   iteration's active rows: it handles linearly dependent rows (a crowd pressed against a wall)
   by construction, and in a pile-up the warm start is usually already the answer. The portable
   numpy path uses a batched primal-dual active-set iteration (Hintermueller-Ito-Kunisch), which
   can cycle on such degenerate crowds (Clarabel then answers). Both stop at an exact KKT point.

Every answer is verified against *all* rows before it is returned. An environment whose
active-set iteration did not converge or whose answer fails the check is re-solved with
Clarabel (the reference interior-point solver). If Clarabel fails too, or reports the QP
infeasible, that environment brakes (u = 0) and the event is reported in ``status``. The nominal
command is never passed through unchecked, and the output never contains NaN.
"""

from __future__ import annotations

import enum
import importlib.util
from functools import lru_cache

import numpy as np

__all__ = ["QPStatus", "solve_barrier_qp", "barrier_constraints", "clarabel_reference"]

#: Classic Robotarium arena, (x_min, x_max, y_min, y_max) in metres.
ARENA = (-1.6, 1.6, -1.0, 1.0)


class QPStatus(enum.IntEnum):
    """Per-environment outcome of :func:`solve_barrier_qp`."""

    NOMINAL = 0  # the nominal command satisfied every row (it is the optimum)
    ACTIVE_SET = 1  # solved by the fast batched active-set path, verified
    CLARABEL = 2  # fast path failed or unverified; Clarabel's answer, verified
    BRAKE = 3  # no verified answer (solver failure or infeasible QP): zero velocity


# Tolerances: a row counts as satisfied if A u - b <= FEAS_TOL (m/s-scale units; the
# Clarabel comparison in the tests asks for 1e-6 on u, these are orders tighter).
FEAS_TOL = 1e-9
_DUAL_TOL = 1e-12
_MAX_ACTIVE_SET_ITERS = 25


@lru_cache(maxsize=64)
def pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, 1)
    return i, j


@lru_cache(maxsize=64)
def _dense_template(n: int, boundary: bool) -> np.ndarray:
    """Constant part of the dense constraint matrix: the boundary rows [4N, N, 2]."""
    m_b = 4 * n if boundary else 0
    a = np.zeros((m_b, n, 2))
    if boundary:
        k = np.arange(n)
        a[4 * k + 0, k, 1] = 1.0  # +y wall
        a[4 * k + 1, k, 1] = -1.0  # -y wall
        a[4 * k + 2, k, 0] = 1.0  # +x wall
        a[4 * k + 3, k, 0] = -1.0  # -x wall
    return a


def _rescale(u_nom: np.ndarray, magnitude_limit: float) -> np.ndarray:
    """Rescale each robot's nominal SI velocity to norm <= magnitude_limit (the certificate's first step)."""
    norms = np.sqrt(np.sum(u_nom * u_nom, axis=-1, keepdims=True))  # [B, N, 1]
    scale = np.minimum(1.0, magnitude_limit / np.maximum(norms, 1e-300))
    return u_nom * scale


def _rhs(x, safety_radius, barrier_gain, boundary, boundary_points, boundary_gain):
    """Right-hand sides b and pair differences. Returns (e [B,P,2], b_pair [B,P], b_bnd [B,4N] or None)."""
    i, j = pairs(x.shape[1])
    e = x[:, i, :] - x[:, j, :]  # [B, P, 2]
    h = np.sum(e * e, axis=-1) - safety_radius**2  # [B, P]
    b_pair = barrier_gain * h**3
    b_bnd = None
    if boundary:
        x_min, x_max, y_min, y_max = boundary_points
        half = safety_radius / 2.0
        g = boundary_gain * barrier_gain
        px, py = x[..., 0], x[..., 1]  # [B, N]
        b_bnd = np.stack(
            [
                g * (y_max - half - py) ** 3,
                g * (py - y_min - half) ** 3,
                g * (x_max - half - px) ** 3,
                g * (px - x_min - half) ** 3,
            ],
            axis=-1,
        ).reshape(x.shape[0], -1)  # [B, 4N], robot-major like the template
    return e, b_pair, b_bnd


def barrier_constraints(
    x: np.ndarray,
    *,
    safety_radius: float = 0.17,
    barrier_gain: float = 100.0,
    boundary: bool = True,
    boundary_points: tuple[float, float, float, float] = ARENA,
    boundary_gain: float = 0.4,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense constraint rows ``A [B, M, 2N]`` and ``b [B, M]`` (pairs first, then 4 wall rows per robot).

    The variable is the robot-major stack (u_0x, u_0y, u_1x, ...). Used by the reference solver,
    the tests and the slow path; the fast path never forms A for screened environments.
    """
    x = np.asarray(x, dtype=np.float64)
    bsz, n, _ = x.shape
    i, j = pairs(n)
    e, b_pair, b_bnd = _rhs(x, safety_radius, barrier_gain, boundary, boundary_points, boundary_gain)
    p = len(i)
    rows = np.arange(p)
    a_pair = np.zeros((bsz, p, n, 2))
    a_pair[:, rows, i, :] = -2.0 * e
    a_pair[:, rows, j, :] = 2.0 * e
    if boundary:
        tmpl = np.broadcast_to(_dense_template(n, True), (bsz, 4 * n, n, 2))
        a = np.concatenate([a_pair, tmpl], axis=1)
        b = np.concatenate([b_pair, b_bnd], axis=1)
    else:
        a, b = a_pair, b_pair
    return a.reshape(bsz, a.shape[1], 2 * n), b


def _fixed_rows(a: np.ndarray, b: np.ndarray, fixed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, int]:
    """Prepend the equalities u_i = 0 of the fixed robots (``fixed`` [N] bool) to one env's rows
    (robot-major variables) and drop the rows that act on fixed robots alone (as the kernel empties
    them): the reference form of a held robot, for Clarabel. Returns (a, b, eq)."""
    if fixed is None or not np.any(fixed):
        return a, b, 0
    cols = (2 * np.flatnonzero(fixed)[:, None] + np.arange(2)).ravel()
    free = np.ones(a.shape[1], dtype=bool)
    free[cols] = False
    keep = np.any(a[:, free] != 0.0, axis=1)  # rows on held robots alone: nobody can act on them
    a, b = a[keep], b[keep]
    eq = np.zeros((cols.size, a.shape[1]))
    eq[np.arange(cols.size), cols] = 1.0
    return np.concatenate([eq, a]), np.concatenate([np.zeros(cols.size), b]), cols.size


def _clarabel_solve(a: np.ndarray, b: np.ndarray, u_hat: np.ndarray, tight: bool = False, eq: int = 0):
    """Solve one QP (a [M, D], b [M], u_hat [D]) with Clarabel; the first ``eq`` rows are
    equalities, the rest ``<=``. Returns u [D] or None."""
    import clarabel
    import scipy.sparse as sp

    d = u_hat.shape[0]
    p = sp.csc_matrix(2.0 * np.eye(d))
    q = -2.0 * u_hat
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    if tight:  # reference mode; without static regularisation 1e-12 is attainable for these QPs
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
        settings.tol_ktratio = 1e-10
        settings.static_regularization_enable = False
        settings.max_iter = 500
    cones = ([clarabel.ZeroConeT(eq)] if eq else []) + [clarabel.NonnegativeConeT(a.shape[0] - eq)]
    solver = clarabel.DefaultSolver(p, q, sp.csc_matrix(a), b, cones, settings)
    sol = solver.solve()
    if sol.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        return _clarabel_solve(a, b, u_hat, eq=eq) if tight else None
    u = np.asarray(sol.x, dtype=np.float64)
    return u if np.all(np.isfinite(u)) else None


def clarabel_reference(x, u_nom, *, safety_radius=0.17, barrier_gain=100.0, magnitude_limit=0.2,
                       boundary=True, boundary_points=ARENA, boundary_gain=0.4, tight=True, fixed=None):
    """Reference answer: one Clarabel solve per environment (NaN rows where Clarabel fails).

    This is the exact reference the fast path is tested against and the "one Clarabel solve per
    env per iteration" baseline of ``fleetbench bench env``. ``fixed`` [B, N] (bool): robots held
    still, as equality constraints u_i = 0 (the fast path's row rewrite is tested against this).
    """
    x = np.asarray(x, dtype=np.float64)
    u_hat = _rescale(np.asarray(u_nom, dtype=np.float64), magnitude_limit)
    a, b = barrier_constraints(x, safety_radius=safety_radius, barrier_gain=barrier_gain, boundary=boundary,
                               boundary_points=boundary_points, boundary_gain=boundary_gain)
    out = np.full_like(u_hat, np.nan)
    for k in range(x.shape[0]):
        ak, bk, eq = _fixed_rows(a[k], b[k], None if fixed is None else fixed[k])
        u = _clarabel_solve(ak, bk, u_hat[k].reshape(-1), tight=tight, eq=eq)
        if u is not None:
            out[k] = u.reshape(-1, 2)
    return out


def _active_set(a_c, b_c, valid, u_hat_flat):
    """Batched primal-dual active set on the dual of min 1/2|u - u_hat|^2 s.t. a_c u <= b_c.

    a_c [S, K, D], b_c [S, K], valid [S, K] (padding rows are invalid), u_hat_flat [S, D].
    Returns (u [S, D], converged [S]). At a converged point the KKT conditions hold exactly:
    rows in the active set are tight with lambda > 0, the others have lambda = 0 and slack >= 0.
    """
    s_, k_, _ = a_c.shape
    q = a_c @ np.swapaxes(a_c, 1, 2)  # [S, K, K]  Gram matrix of the rows
    c = np.einsum("skd,sd->sk", a_c, u_hat_flat) - b_c  # [S, K]  violation of u_hat
    eye = np.eye(k_)
    ridge = 1e-13 * eye  # row norms are >= 2 sqrt(2) * 0.17 (pairs) or 1 (walls): a negligible ridge
    active = valid & (c > 0.0)
    lam = np.zeros((s_, k_))
    converged = np.zeros(s_, dtype=bool)
    for _ in range(_MAX_ACTIVE_SET_ITERS):
        af = active.astype(np.float64)
        qm = q * af[:, :, None] * af[:, None, :] + eye * (1.0 - af)[:, :, None] + ridge
        lam = np.linalg.solve(qm, (c * af)[..., None])[..., 0]  # [S, K]
        slack_viol = c - np.einsum("skl,sl->sk", q, lam)  # A u - b at u = u_hat - A^T lam
        new_active = valid & (lam + slack_viol > _DUAL_TOL)
        converged = np.all(new_active == active, axis=1)
        if converged.all():
            break
        active = new_active
    u = u_hat_flat - np.einsum("skd,sk->sd", a_c, lam)
    ok = converged & np.isfinite(u).all(axis=1) & (lam >= -1e-10).all(axis=1)
    return u, ok


@lru_cache(maxsize=64)
def _diff_matrix(n: int) -> np.ndarray:
    """[N, P] with +1 at robot i and -1 at robot j in pair column (i, j): ``pos @ D`` gives x_i - x_j."""
    i, j = pairs(n)
    d = np.zeros((n, len(i)))
    d[i, np.arange(len(i))] = 1.0
    d[j, np.arange(len(i))] = -1.0
    return d


@lru_cache(maxsize=64)
def _wall_rows(n: int) -> np.ndarray:
    """Constant wall rows [4N, 2, N] in coordinate-major variable order, matching the bound layout
    ``[upper (x, y) per robot, lower (x, y) per robot]`` used by :func:`_filter`."""
    a = np.zeros((2, 2, n, 2, n))  # (upper/lower, coord, robot) -> (coord, robot)
    k = np.arange(n)
    for c in range(2):
        a[0, c, k, c, k] = 1.0  # +u_c <= upper bound
        a[1, c, k, c, k] = -1.0  # -u_c <= lower bound
    return a.reshape(4 * n, 2, n)


#: Which fast path ``method="auto"`` uses: "kernel" (numba) when installed, else "numpy". The kernel
#: itself is imported at the first compiled solve, not here: numba's import would cost every
#: command's start (``fleetbench list``, ``--help``) about 0.2 s.
FAST_PATH = "kernel" if importlib.util.find_spec("numba") is not None else "numpy"
_filter_kernel = None
_KERNEL_FAILED = 255  # _qp_kernel.FAILED (checked when the kernel loads)


def _load_kernel():
    """The compiled kernel, imported once; None (and the numpy path from then on) if numba is
    installed but does not import."""
    global _filter_kernel, FAST_PATH
    if _filter_kernel is None and FAST_PATH == "kernel":
        try:
            from ._qp_kernel import FAILED, filter_batch
        except ImportError:  # pragma: no cover - a broken numba install
            FAST_PATH = "numpy"
            return None
        assert FAILED == _KERNEL_FAILED
        _filter_kernel = filter_batch
    return _filter_kernel

#: The method behind it, recorded in every run's config.json (``versions.barrier_qp``).
FAST_PATH_SOLVER = ("compiled Goldfarb-Idnani dual active set, warm-started" if FAST_PATH == "kernel"
                    else "numpy primal-dual active set (Hintermueller-Ito-Kunisch)")


def _filter(px, py, ux, uy, r_s, gamma, lim, boundary, bpts, bgain, method, warm=None, fixed=None):
    """Core of :func:`solve_barrier_qp` on split components, each ``[B, N]`` (the env hot path).

    ``warm`` ([B, M] uint8, M rows per env, or None) carries the compiled path's active rows from
    one call to the next; consecutive simulator iterations pass the same array. ``fixed`` ([B, N]
    bool or None): robots held still (velocity 0; the others keep clear of them)."""
    if method == "auto" and FAST_PATH == "kernel" and _load_kernel() is not None:
        return _filter_compiled(px, py, ux, uy, r_s, gamma, lim, boundary, bpts, bgain, warm, fixed)
    out = _filter_numpy(px, py, ux, uy, r_s, gamma, lim, boundary, bpts, bgain, "auto" if method == "numpy" else method)
    if fixed is not None and fixed.any():  # the portable path hands envs with held robots to Clarabel
        held = np.flatnonzero(fixed.any(axis=1))
        for o, h in zip(out, _filter_numpy(px[held], py[held], ux[held], uy[held], r_s, gamma, lim, boundary, bpts,
                                           bgain, "clarabel", fixed[held])):
            o[held] = h
    return out


def qp_rows(n: int, boundary: bool = True) -> int:
    """Rows of one environment's barrier QP: one per pair, four walls per robot."""
    return n * (n - 1) // 2 + (4 * n if boundary else 0)


def _filter_compiled(px, py, ux, uy, r_s, gamma, lim, boundary, bpts, bgain, warm=None, fixed=None):
    out_x, out_y = np.empty_like(px), np.empty_like(px)
    status = np.empty(px.shape[0], dtype=np.uint8)
    if warm is None:
        warm = np.zeros((px.shape[0], qp_rows(px.shape[1], boundary)), dtype=np.uint8)
    if fixed is None:
        fixed = _no_fixed(px.shape)
    _load_kernel()(px, py, ux, uy, r_s, gamma, lim, bpts[0], bpts[1], bpts[2], bpts[3], bgain, boundary,
                   out_x, out_y, status, warm, fixed)
    failed = np.flatnonzero(status == _KERNEL_FAILED)
    status = status.astype(np.int8)
    if failed.size:  # rare: Clarabel answers these envs (and brakes them if it cannot)
        fx, fy, fs = _filter_numpy(px[failed], py[failed], ux[failed], uy[failed], r_s, gamma, lim, boundary,
                                   bpts, bgain, "clarabel", fixed[failed])
        out_x[failed], out_y[failed], status[failed] = fx, fy, fs
    return out_x, out_y, status


@lru_cache(maxsize=16)
def _no_fixed(shape: tuple[int, int]) -> np.ndarray:
    return np.zeros(shape, dtype=np.bool_)


def _filter_numpy(px, py, ux, uy, r_s, gamma, lim, boundary, bpts, bgain, method, fixed=None):
    """Vectorised numpy fast path (and, with ``method="clarabel"``, the per-env Clarabel path;
    only that path takes ``fixed`` [B, N], as equality rows).

    Returns ``(ux, uy, status [B])``. Written for few numpy calls: the screen is about 30 small
    array operations for the whole batch; the solve touches only environments that need it, and
    environments where only wall rows can be active are solved in closed form (a box clip).
    """
    bsz, n = px.shape
    status = np.zeros(bsz, dtype=np.int8)
    n2 = ux * ux + uy * uy
    scale = np.minimum(1.0, lim / np.sqrt(np.maximum(n2, 1e-300)))
    pos = np.stack([px, py], axis=1)  # [B, 2, N] coordinate-major
    u = np.stack([ux * scale, uy * scale], axis=1)  # [B, 2, N]
    dmat = _diff_matrix(n)
    e = pos @ dmat  # [B, 2, P] x_i - x_j
    d2 = np.sum(e * e, axis=1)  # [B, P]
    h = d2 - r_s * r_s
    b_pair = gamma * h * h * h
    lhs_pair = -2.0 * np.sum(e * (u @ dmat), axis=1)
    viol = np.any(lhs_pair > b_pair, axis=1)
    if boundary:
        x_min, x_max, y_min, y_max = bpts
        half = r_s / 2.0
        g = bgain * gamma
        up = np.array([[x_max - half], [y_max - half]]) - pos  # [B, 2, N] room to the upper walls
        lo = pos - np.array([[x_min + half], [y_min + half]])  # room to the lower walls
        b_up, b_lo = g * up * up * up, g * lo * lo * lo  # u <= b_up and -u <= b_lo
        viol |= np.any((u > b_up) | (-u > b_lo), axis=(1, 2))
    if method == "auto":
        need = np.flatnonzero(viol)
    else:
        need = np.arange(bsz)
    if need.size == 0:
        return u[:, 0], u[:, 1], status
    s_ = need.size
    un = u[need]  # [S, 2, N]
    sol = np.zeros((s_, 2, n))
    failed = np.ones(s_, dtype=bool)
    if method == "auto":
        bp = b_pair[need]
        if boundary:
            bw = np.concatenate([b_up[need].reshape(s_, 2 * n), b_lo[need].reshape(s_, 2 * n)], axis=1)
        else:
            bw = np.zeros((s_, 0))
        safe = np.all(bp >= 0.0, axis=1) & np.all(bw >= 0.0, axis=1)  # u = 0 feasible
        # Prune rows that cannot be active: b_k > |u_hat| |A_k| (|A_k| = 2 sqrt(2) |e| for pairs).
        radius = np.sqrt(np.sum(un * un, axis=(1, 2)))[:, None]  # [S, 1]
        rel_pair = bp <= radius * (2.0 * np.sqrt(2.0 * d2[need])) * (1.0 + 1e-9) + 1e-12
        # (a) only wall rows can be active: the QP is separable, its solution is a box clip.
        box = safe & ~np.any(rel_pair, axis=1)
        if box.any() and boundary:
            sol[box] = np.minimum(np.maximum(un[box], -b_lo[need[box]]), b_up[need[box]])
            failed[box] = False
        elif box.any():
            sol[box] = un[box]
            failed[box] = False
        # (b) pair rows involved (or an unsafe state): batched active set on the relevant rows.
        rest = np.flatnonzero(~box)
        if rest.size:
            r_ = rest.size
            rel = np.concatenate([rel_pair[rest], bw[rest] <= radius[rest] * (1.0 + 1e-9) + 1e-12], axis=1)
            rel[~safe[rest]] = True  # no pruning guarantee without a feasible 0: keep every row
            k = int(rel.sum(axis=1).max())
            order = np.argsort(~rel, axis=1, kind="stable")[:, :k]  # [R, K] relevant rows first
            rows = np.arange(r_)[:, None]
            ep = e[need[rest]]  # [R, 2, P]
            a_pair = -2.0 * np.swapaxes(ep, 1, 2)[:, :, :, None] * dmat.T[None, :, None, :]  # [R, P, 2, N]
            a_all = np.concatenate([a_pair, np.broadcast_to(_wall_rows(n), (r_, 4 * n, 2, n))], axis=1)
            a_all = a_all.reshape(r_, -1, 2 * n) if boundary else a_pair.reshape(r_, -1, 2 * n)
            b_all = np.concatenate([bp[rest], bw[rest]], axis=1)
            valid = rel[rows, order]
            a_c = a_all[rows, order] * valid[..., None]
            b_c = np.where(valid, b_all[rows, order], 1.0)
            x_r, ok = _active_set(a_c, b_c, valid, un[rest].reshape(r_, 2 * n))
            unsafe = np.flatnonzero(~safe[rest] & ok)
            if unsafe.size:  # verify every row explicitly
                resid = np.einsum("smd,sd->sm", a_all[unsafe], x_r[unsafe]) - b_all[unsafe]
                ok[unsafe] = np.all(resid <= FEAS_TOL, axis=1)
            sol[rest] = x_r.reshape(r_, 2, n)
            failed[rest] = ~ok
        status[need[~failed]] = QPStatus.ACTIVE_SET
    if failed.any():
        fidx = np.flatnonzero(failed)
        a_f, b_f = barrier_constraints(np.stack([px[need[fidx]], py[need[fidx]]], axis=-1), safety_radius=r_s,
                                       barrier_gain=gamma, boundary=boundary, boundary_points=bpts,
                                       boundary_gain=bgain)  # robot-major variables
        uh_rm = np.swapaxes(un[fidx], 1, 2).reshape(fidx.size, 2 * n)
        for q, sidx in enumerate(fidx):
            fx = None if fixed is None else fixed[need[sidx]]
            a_q, b_q, eq = _fixed_rows(a_f[q], b_f[q], fx)
            try:
                cand = _clarabel_solve(a_q, b_q, uh_rm[q], tight=True, eq=eq)
            except Exception:  # noqa: BLE001 - any solver error means: no verified answer
                cand = None
            if eq:  # exactly 0 where held (Clarabel's equalities hold to its tolerance)
                cand = None if cand is None else np.where(np.repeat(fx, 2), 0.0, cand)
            if cand is not None and np.all(a_q[eq:] @ cand - b_q[eq:] <= 1e-7):
                sol[sidx] = cand.reshape(n, 2).T
                status[need[sidx]] = QPStatus.CLARABEL
            else:
                sol[sidx] = 0.0
                status[need[sidx]] = QPStatus.BRAKE
    u[need] = sol
    return u[:, 0], u[:, 1], status


def solve_barrier_qp(
    x: np.ndarray,
    u_nom: np.ndarray,
    *,
    safety_radius: float = 0.17,
    barrier_gain: float = 100.0,
    magnitude_limit: float = 0.2,
    boundary: bool = True,
    boundary_points: tuple[float, float, float, float] = ARENA,
    boundary_gain: float = 0.4,
    method: str = "auto",
    fixed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Filter nominal SI velocities through the barrier certificate, for a batch of environments.

    Args:
        x: ``[B, N, 2]`` projected SI positions. u_nom: ``[B, N, 2]`` nominal SI velocities.
        method: ``"auto"`` (screen + prune + active set, Clarabel fallback; compiled when numba is
            available), ``"numpy"`` (the same method, vectorised numpy) or ``"clarabel"`` (one
            Clarabel solve per environment; the slow reference used by the benchmark).
        fixed: ``[B, N]`` bool or None: robots held still (their velocity is 0, the others keep
            clear of them; the battery-aware barrier of docs/energy.md 6).

    Returns:
        ``(u [B, N, 2], status [B])`` with ``status`` values of :class:`QPStatus`.
    """
    x = np.asarray(x, dtype=np.float64)
    u_nom = np.asarray(u_nom, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 2 or u_nom.shape != x.shape:
        raise ValueError(f"x and u_nom must both have shape [B, N, 2]; got {x.shape} and {u_nom.shape}")
    if method not in ("auto", "numpy", "clarabel"):
        raise ValueError(f"method must be 'auto', 'numpy' or 'clarabel', got {method!r}")
    ux, uy, status = _filter(np.ascontiguousarray(x[..., 0]), np.ascontiguousarray(x[..., 1]),
                             np.ascontiguousarray(u_nom[..., 0]), np.ascontiguousarray(u_nom[..., 1]),
                             safety_radius, barrier_gain, magnitude_limit, boundary, boundary_points,
                             boundary_gain, method, None, None if fixed is None else np.asarray(fixed, dtype=np.bool_))
    return np.stack([ux, uy], axis=-1), status
