"""The barrier QP: exactness against Clarabel (directly and through cvxpy), statuses, fallbacks."""

import numpy as np
import pytest

import fleetbench.scenarios.cbf as cbf
from fleetbench.scenarios.cbf import QPStatus, barrier_constraints, clarabel_reference, solve_barrier_qp
from conftest import safe_instances


@pytest.mark.parametrize("n,count", [(4, 1200), (7, 1200), (14, 600)])
def test_fast_path_matches_clarabel(n, count, rng):
    x = safe_instances(rng, count, n)
    u_nom = rng.normal(0.0, 0.2, size=(count, n, 2))
    u, status = solve_barrier_qp(x, u_nom)
    ref = clarabel_reference(x, u_nom)
    assert not np.isnan(ref).any(), "Clarabel failed on a feasible instance"
    assert np.abs(u - ref).max() < 1e-6
    assert np.isin(status, [QPStatus.NOMINAL, QPStatus.ACTIVE_SET, QPStatus.CLARABEL]).all()
    # the instances exercise the solver: most need a real solve
    assert (status != QPStatus.NOMINAL).mean() > 0.5
    # and the answer is feasible for every row
    a, b = barrier_constraints(x)
    assert (np.einsum("bmd,bd->bm", a, u.reshape(count, -1)) - b).max() <= 1e-9


def _pile_up(monkeypatch, n, drive, steps, num_envs=4, seed=0):
    """Every barrier QP of a real pile-up (inputs, warm-started answers, statuses), recorded in the loop.

    ``drive``: an action index every robot keeps choosing (a pile-up against one wall), or
    "centre" (each robot heads for the arena centre: a crowd with no wall to lean on)."""
    from fleetbench import scenarios
    import fleetbench.scenarios.fleet as fleet

    recorded = []
    real = fleet._filter

    def recording_filter(*args):
        out = real(*args)
        fixed = args[12] if len(args) > 12 and args[12] is not None else np.zeros(args[0].shape, bool)
        recorded.append((np.stack(args[0:2], -1).copy(), np.stack(args[2:4], -1).copy(),
                         np.stack(out[:2], -1).copy(), out[2].copy(), args[4], fixed.copy()))
        return out

    monkeypatch.setattr(fleet, "_filter", recording_filter)
    env = scenarios.make(f"navigation-n{n}", num_envs=num_envs, seed=seed, battery="off")
    env.reset()
    for _ in range(steps):
        if drive == "centre":
            x, y = env.poses[..., 0], env.poses[..., 1]
            a = np.where(np.abs(x) > np.abs(y), np.where(x > 0, 3, 4), np.where(y > 0, 2, 1))
        else:
            a = np.full((num_envs, n), drive)
        r = env.step(a)
        assert r.info["collisions"].sum() == 0  # the physical rule: no two centres within 0.11 m
    return recorded


@pytest.mark.parametrize("n,drive", [(14, 4), (14, 1), (7, "centre")])
def test_pile_ups_are_solved_exactly_without_fallbacks(monkeypatch, n, drive):
    """Crowded scenes: the dual active set stays exact and answers (almost) every QP itself.

    Clarabel, even at 1e-12 tolerances, may stop early on these degenerate QPs (many nearly
    dependent active rows), so its answer is a bound, not the truth: for the strongly convex
    objective f(u) = |u - u_hat|^2 and any feasible u, f(u) - f(u*) >= |u - u*|^2. Ours must be
    feasible, no worse than Clarabel's objective, and within that distance of Clarabel's answer."""
    recorded = _pile_up(monkeypatch, n, drive, steps=40)
    statuses = np.concatenate([r[3] for r in recorded])
    assert (statuses == QPStatus.BRAKE).sum() == 0
    assert (statuses == QPStatus.CLARABEL).mean() <= 0.001  # issue 11: at most 0.1% fallbacks
    assert (statuses == QPStatus.ACTIVE_SET).mean() > 0.5  # a real pile-up: most QPs need a solve
    sample = recorded[60::12]  # after the crowd formed
    x = np.concatenate([r[0] for r in sample])
    u_nom = np.concatenate([r[1] for r in sample])
    u_loop = np.concatenate([r[2] for r in sample])
    fixed = np.concatenate([r[5] for r in sample])  # parked robots are held in the QP
    r_s = sample[0][4]
    assert all(r[4] == r_s for r in sample)
    u_cold, _ = solve_barrier_qp(x, u_nom, safety_radius=r_s, fixed=fixed)  # no warm start: the same answer
    assert np.abs(u_cold - u_loop).max() < 1e-9
    a, b = barrier_constraints(x, safety_radius=r_s)
    count = len(x)
    assert (np.einsum("bmd,bd->bm", a, u_loop.reshape(count, -1)) - b).max() <= 1e-9
    ref = clarabel_reference(x, u_nom, safety_radius=r_s, fixed=fixed)
    u_hat = np.where(fixed[..., None], 0.0, cbf._rescale(u_nom, 0.2))  # a held robot's nominal is 0
    f = lambda u: np.sum((u - u_hat) ** 2, axis=(1, 2))  # noqa: E731
    ref_viol = (np.einsum("bmd,bd->bm", a, ref.reshape(count, -1)) - b).max(axis=1)
    assert np.all(ref_viol <= 1e-7), "Clarabel's reference is not feasible"
    assert np.all(f(u_loop) <= f(ref) + 1e-12)
    dist2 = np.sum((u_loop - ref) ** 2, axis=(1, 2))
    assert np.all(dist2 <= np.maximum(f(ref) - f(u_loop), 0.0) + 1e-12)


def test_a_warm_start_changes_the_speed_not_the_answer(rng):
    """Any warm set, even a wrong one (random rows, rows that are not relevant or dependent), gives
    the cold solve's answer: the kernel re-checks the warm rows' multipliers and independence."""
    for n in (4, 7, 14):
        x = safe_instances(rng, 300, n)
        u_nom = rng.normal(0.0, 0.2, size=(300, n, 2))
        args = [np.ascontiguousarray(a) for a in (x[..., 0], x[..., 1], u_nom[..., 0], u_nom[..., 1])]
        k = (0.17, 100.0, 0.2, True, cbf.ARENA, 0.4)
        cold = cbf._filter_compiled(*args, *k, None)
        for density in (0.05, 0.3, 1.0):
            warm = (rng.random((300, cbf.qp_rows(n))) < density).astype(np.uint8)
            ux, uy, st = cbf._filter_compiled(*args, *k, warm)
            assert (st == cold[2]).all()
            assert np.abs(ux - cold[0]).max() < 1e-9 and np.abs(uy - cold[1]).max() < 1e-9


def test_numpy_path_equals_compiled_path(rng):
    for n in (4, 7, 14):
        x = safe_instances(rng, 200, n)
        u_nom = rng.normal(0.0, 0.2, size=(200, n, 2))
        u_fast, st_fast = solve_barrier_qp(x, u_nom, method="auto")
        u_np, st_np = solve_barrier_qp(x, u_nom, method="numpy")
        assert np.abs(u_fast - u_np).max() < 1e-9
        assert ((st_fast == QPStatus.NOMINAL) == (st_np == QPStatus.NOMINAL)).all()


def test_independent_cvxpy_formulation_agrees(rng):
    """The reference is built by barrier_constraints; check it against cvxpy written from the formulas."""
    cp = pytest.importorskip("cvxpy")
    n = 5
    x = safe_instances(rng, 40, n)
    u_nom = rng.normal(0.0, 0.25, size=(40, n, 2))
    u_fast, _ = solve_barrier_qp(x, u_nom)
    g, r_s = 100.0, 0.17
    for k in range(40):
        norms = np.linalg.norm(u_nom[k], axis=1, keepdims=True)
        uh = u_nom[k] * np.minimum(1.0, 0.2 / norms)
        u = cp.Variable((n, 2))
        cons = []
        for i in range(n):
            for j in range(i + 1, n):
                e = x[k, i] - x[k, j]
                cons.append(-2 * e @ (u[i] - u[j]) <= g * (e @ e - r_s**2) ** 3)
            px, py = x[k, i]
            cons += [u[i, 1] <= 0.4 * g * (1.0 - r_s / 2 - py) ** 3, -u[i, 1] <= 0.4 * g * (py + 1.0 - r_s / 2) ** 3,
                     u[i, 0] <= 0.4 * g * (1.6 - r_s / 2 - px) ** 3, -u[i, 0] <= 0.4 * g * (px + 1.6 - r_s / 2) ** 3]
        prob = cp.Problem(cp.Minimize(cp.sum_squares(u - uh)), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12,
                   static_regularization_enable=False, max_iter=500)
        assert prob.status == "optimal"
        assert np.abs(u.value - u_fast[k]).max() < 1e-6


def test_nominal_command_is_returned_when_it_satisfies_every_row():
    x = np.array([[[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]])
    u_nom = np.array([[[0.05, 0.0], [0.0, 0.05], [0.3, 0.4]]])  # last one gets rescaled to 0.2
    u, st = solve_barrier_qp(x, u_nom)
    assert st[0] == QPStatus.NOMINAL
    np.testing.assert_allclose(u[0], [[0.05, 0.0], [0.0, 0.05], [0.12, 0.16]], atol=1e-15)


def test_head_on_pair_is_slowed_and_stays_safe():
    x = np.array([[[-0.1, 0.0], [0.1, 0.0]]])  # 0.2 apart, barely above r_s = 0.17
    u, st = solve_barrier_qp(x, np.array([[[0.2, 0.0], [-0.2, 0.0]]]))
    assert st[0] == QPStatus.ACTIVE_SET
    e = x[0, 0] - x[0, 1]
    h = e @ e - 0.17**2
    assert -2 * e @ (u[0, 0] - u[0, 1]) <= 100 * h**3 + 1e-12
    assert u[0, 0, 0] < 0.2 and u[0, 1, 0] > -0.2


def _column_of_overlapping_robots():
    # 13 robots stacked from wall to wall 0.158 apart (< r_s): every pair row demands separation,
    # both walls push inwards -> the QP is infeasible.
    y = np.linspace(-0.95, 0.95, 13)
    return np.stack([np.zeros(13), y], axis=-1)[None]


def test_infeasible_qp_brakes_without_nan():
    x = _column_of_overlapping_robots()
    u, st = solve_barrier_qp(x, np.full((1, 13, 2), 0.1))
    assert st[0] == QPStatus.BRAKE
    assert np.all(u == 0.0) and not np.isnan(u).any()


def test_injected_solver_failures_brake(monkeypatch, rng):
    """Fast path reports failure and Clarabel raises: every env needing a solve brakes."""
    x = safe_instances(rng, 50, 7)
    u_nom = rng.normal(0.0, 0.2, size=(50, 7, 2))
    _, st_ok = solve_barrier_qp(x, u_nom)

    real_kernel = cbf._load_kernel()

    def failing_kernel(*args):  # the real kernel, then every env that needed a solve "fails"
        status = args[-3]  # (..., out_x, out_y, status, warm, fixed)
        real_kernel(*args)
        status[status != 0] = cbf._KERNEL_FAILED

    def raising_clarabel(*a, **k):
        raise RuntimeError("injected solver failure")

    monkeypatch.setattr(cbf, "_filter_kernel", failing_kernel)
    monkeypatch.setattr(cbf, "_active_set", lambda a_c, b_c, valid, uh: (uh * np.nan, np.zeros(len(uh), bool)))
    monkeypatch.setattr(cbf, "_clarabel_solve", raising_clarabel)
    u, st = solve_barrier_qp(x, u_nom)
    needed = st_ok != QPStatus.NOMINAL
    assert (st[needed] == QPStatus.BRAKE).all() and (st[~needed] == QPStatus.NOMINAL).all()
    assert np.all(u[needed] == 0.0) and not np.isnan(u).any()
    u2, st2 = solve_barrier_qp(x, u_nom, method="numpy")
    assert (st2[needed] == QPStatus.BRAKE).all() and not np.isnan(u2).any()


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="shape"):
        solve_barrier_qp(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="method"):
        solve_barrier_qp(np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), method="cvxopt")


@pytest.mark.parametrize("n", [4, 7, 14])
def test_held_robots_stay_still_and_match_clarabel(n, rng):
    """The battery-aware barrier: a held robot's velocity is exactly 0 and the others keep clear of
    it. The compiled path rewrites its rows (a pair row with one held robot acts on the other alone);
    the reference is Clarabel with equality rows u_i = 0, an independent formulation."""
    count = 400
    x = safe_instances(rng, count, n)
    u_nom = rng.normal(0.0, 0.2, size=(count, n, 2))
    fixed = rng.random((count, n)) < 0.3
    fixed[:8] = True  # all held
    fixed[8:16] = False  # none held
    u, status = solve_barrier_qp(x, u_nom, fixed=fixed)
    ref = clarabel_reference(x, u_nom, fixed=fixed)
    assert not np.isnan(ref).any()
    assert np.abs(u - ref).max() < 1e-6
    assert np.all(u[fixed] == 0.0)
    assert (status == QPStatus.ACTIVE_SET).mean() > 0.3  # the instances need real solves
    a, b = barrier_constraints(x)
    assert (np.einsum("bmd,bd->bm", a, u.reshape(count, -1)) - b).max() <= 1e-9
    # the portable path hands held environments to Clarabel: the same answers
    u_np, _ = solve_barrier_qp(x, u_nom, fixed=fixed, method="numpy")
    assert np.abs(u_np - ref).max() < 1e-6 and np.all(u_np[fixed] == 0.0)
    # nothing held is the plain QP
    u_none, _ = solve_barrier_qp(x[8:16], u_nom[8:16])
    np.testing.assert_array_equal(u_none, u[8:16])


def test_overlapping_held_robots_are_left_alone():
    """Two held robots closer than the safety radius (a spent robot stopped next to a parked one):
    neither can act on their pair row, so it is empty, and the free robots are still filtered
    exactly (the reference drops the same rows)."""
    x = np.array([[[0.0, 0.0], [0.1, 0.0], [0.6, 0.0], [0.3, 0.6]]])
    u_nom = np.array([[[0.1, 0.0], [0.0, 0.1], [-0.2, 0.0], [0.0, -0.2]]])
    fixed = np.array([[True, True, False, False]])
    u, status = solve_barrier_qp(x, u_nom, fixed=fixed)
    ref = clarabel_reference(x, u_nom, fixed=fixed)
    assert status[0] != QPStatus.BRAKE and np.all(u[0, :2] == 0.0)
    assert np.abs(u - ref).max() < 1e-6
