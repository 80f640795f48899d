"""A fleetbench policy as a Robotarium testbed script (exported by ``fleetbench export``).

Runs unchanged on the Robotarium (numpy, the standard library and the classic ``rps`` package
only) and locally with ``fleetbench testbed run EXPORT_DIR``. Everything the trained policy
needs is in ``policy.npz`` next to this file: the GRU actor, the energy predictor and the
scenario's constants.

Per RL step (``substeps`` testbed iterations, as in training): every robot observes
[x, y, theta, g_x - x, g_y - y, own battery, the fleet's batteries], the numpy GRU actor picks the
greedy action among those the safety mask allows, the action moves the robot's waypoint, and the
testbed's CLF controller and unicycle barrier certificate with boundary drive the robots there
(with the training's certificate parameters: by default a safety radius and projection distance
that keep robot centres a body's diameter apart, the rule the testbed's validator counts). A robot
that reaches its goal is parked there: it holds its goal for the rest of the episode, and the
episode ends when every robot is parked and none is lost (fleetbench's environment v2).
Batteries follow the predictor (in simulation) or measured power (on hardware: see
``measured_power_mW``); with the default motion drain only the power above each robot's idle
draw drains them (on hardware, the idle draw is measured at rest before the first episode). A
robot below b_crit is depleted and stops where it is.

Environment variables: FLEETBENCH_SEED (default 0), FLEETBENCH_EPISODES (default 1).
At the end one JSON line reports what the script observed.
"""

import json
import os

import numpy as np
import rps.robotarium as robotarium
from rps.utilities.barrier_certificates import create_unicycle_barrier_certificate_with_boundary
from rps.utilities.controllers import create_clf_unicycle_position_controller

HERE = os.path.dirname(os.path.abspath(__file__))
ACTIONS = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])
ARENA = (-1.6, 1.6, -1.0, 1.0)
ROBOT_DIAMETER = 0.11


def load_policy(path):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    cfg = json.loads(str(arrays.pop("config")))
    return cfg, arrays


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


class Actor:
    """The trained GRU actor in numpy: Dense -> ReLU -> GRU -> Dense -> ReLU -> Dense (logits)."""

    def __init__(self, w):
        self.w = w
        self.hidden = w["gru_w_hh"].shape[1]

    def step(self, x, h):
        w = self.w
        z = np.maximum(x @ w["inp_w"].T + w["inp_b"], 0.0)
        gi = z @ w["gru_w_ih"].T + w["gru_b_ih"]
        gh = h @ w["gru_w_hh"].T + w["gru_b_hh"]
        hs = self.hidden
        r = sigmoid(gi[:, :hs] + gh[:, :hs])
        u = sigmoid(gi[:, hs:2 * hs] + gh[:, hs:2 * hs])
        n = np.tanh(gi[:, 2 * hs:] + r * gh[:, 2 * hs:])
        h = (1.0 - u) * n + u * h
        y = np.maximum(h @ w["mid_w"].T + w["mid_b"], 0.0)
        return y @ w["out_w"].T + w["out_b"], h


def masked_probs(logits, mask):
    z = np.where(mask, logits, -1e9)
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z) * mask
    return e / e.sum(axis=-1, keepdims=True)


class Predictor:
    """The 7,041-parameter energy predictor (mW), normalisation folded in, output clamped to [0, p_max]."""

    def __init__(self, w, p_max):
        w0 = w["pred_w0"] / w["pred_in_std"][None, :]
        self.layers = [(w0.T, w["pred_b0"] - w0 @ w["pred_in_mean"])]
        self.layers += [(w[f"pred_w{i}"].T, w[f"pred_b{i}"]) for i in (1, 2)]
        self.layers.append((w["pred_w3"].T * w["pred_out_std"], w["pred_b3"] * w["pred_out_std"] + w["pred_out_mean"]))
        self.p_max = p_max

    def __call__(self, x):
        h = x
        for wk, bk in self.layers[:-1]:
            h = np.maximum(h @ wk + bk, 0.0)
        wk, bk = self.layers[-1]
        return np.clip((h @ wk + bk)[..., 0], 0.0, self.p_max)


def measured_power_mW(robot_object):
    """Hook for hardware: return the INA260 power of every robot (array [N], mW) when the testbed
    exposes it, and the battery then follows the measurement (the predictor still runs, fed the
    measured power as its lags, and still drives the mask). In simulation: None."""
    return None


class Battery:
    """Battery fractions [N]: every iteration the power above each robot's idle draw (the motion
    drain, or all of it for ``battery_drain = "total"``) drains them, predicted or measured."""

    def __init__(self, cfg, pred, n, offset_mW=None):
        self.cfg, self.pred, self.n = cfg, pred, n
        self.level = np.full(n, cfg["initial_battery"])
        self.k = cfg["energy_cost_multiplier"] * 1e-3 * cfg["time_step"] / cfg["capacity_J"]
        self.off = np.full(n, cfg["drain_offset_mW"]) if offset_mW is None else np.asarray(offset_mW, dtype=float)
        self.feat = np.zeros((n, 11))
        self.feat[:, 6:] = cfg["idle_mW"]

    def drain(self, v, w, measured=None):
        f = self.feat
        f[:, 2], f[:, 3] = v - f[:, 0], w - f[:, 1]
        f[:, 0], f[:, 1], f[:, 4], f[:, 5] = v, w, np.abs(v), np.abs(w)
        p = self.pred(f)
        if measured is not None:
            p = np.asarray(measured, dtype=float)
        f[:, 7:] = f[:, 6:-1].copy()
        f[:, 6] = p
        self.level -= self.k * np.maximum(p - self.off, 0.0)

    def mask(self, poses, t, lost, clf):
        """[N, 5] allowed actions: threshold fallback + the predictive check (paper / invariant),
        the same rule as fleetbench's simulator (docs/energy.md section 6): a move is charged its
        own step and the settling step after it, above a floor plus the reserve for the steps left."""
        cfg = self.cfg
        mode = cfg["mask"]
        mask = np.ones((self.n, 5), dtype=bool)
        if mode == "off":
            return mask
        if mode in ("paper", "invariant"):
            steps_left = min(max(cfg["horizon"] - t - 2, 0), cfg["horizon"])
            reserve = self.k * cfg["reserve_mWit"][steps_left]
            floor = cfg["b_mask"] if mode == "invariant" else cfg["b_crit"]
            worst = 2 * self.k * (self.pred.p_max - self.off) * cfg["substeps"]
            for i in np.flatnonzero((self.level - worst - reserve < floor) & ~lost):
                use = self.rollout_use(i, poses[:, i], clf)
                mask[i, 1:] &= self.level[i] - use[1:] >= floor + reserve
        mask[:, 1:] &= (self.level >= cfg["b_mask"])[:, None]
        mask[:, 0] = True
        return mask

    def rollout_use(self, i, pose, clf):
        """Predicted battery use of robot i for each of the 5 candidate actions: the CLF's commands
        toward the candidate waypoint over the step (kinematic, no barrier), then one idle step."""
        cfg = self.cfg
        wps = clip_waypoints(pose[:2][None, :] + cfg["step_size"] * ACTIONS, cfg).T  # [2, 5]
        x = np.repeat(pose[:, None], 5, axis=1).astype(float)  # [3, 5]
        f = np.repeat(self.feat[i:i + 1], 5, axis=0)
        total = np.zeros(5)
        dt = cfg["time_step"]
        for ph in range(2):
            for it in range(cfg["substeps"]):
                if ph == 0 and it % cfg["filter_every"] == 0:
                    dxu = clip_wheels(clf(x, wps))
                v, w = (dxu[0], dxu[1]) if ph == 0 else (np.zeros(5), np.zeros(5))
                f[:, 2], f[:, 3] = v - f[:, 0], w - f[:, 1]
                f[:, 0], f[:, 1], f[:, 4], f[:, 5] = v, w, np.abs(v), np.abs(w)
                p = self.pred(f)
                total += np.maximum(p - self.off[i], 0.0)
                f[:, 7:] = f[:, 6:-1].copy()
                f[:, 6] = p
                if ph == 0:
                    th = x[2] + dt * w
                    x = np.vstack([x[0] + dt * v * np.cos(x[2]), x[1] + dt * v * np.sin(x[2]),
                                   np.arctan2(np.sin(th), np.cos(th))])
        return self.k * total


def clip_waypoints(wp, cfg):
    ins = cfg["waypoint_inset"]
    return np.clip(wp, [ARENA[0] + ins, ARENA[2] + ins], [ARENA[1] - ins, ARENA[3] - ins])


def clip_wheels(dxu, r=0.016, l=0.105, lim=12.5):
    """Wheel-speed saturation (what fleetbench's simulator and the robots apply), for the predictor's input."""
    v, w = dxu[0], dxu[1]
    pl = np.clip((2 * v - l * w) / (2 * r), -lim, lim)
    pr = np.clip((2 * v + l * w) / (2 * r), -lim, lim)
    return np.vstack([r / 2 * (pl + pr), r / l * (pr - pl)])


def within_limits(dxu, w_max=0.4 / 0.11):
    """The command the script sends: wheels saturated just inside 12.5 rad/s and |w| <= 2 v_max / d
    (the classic simulator's set_velocities limit), so both the official simulator and the shim
    apply it unchanged and count no actuator error."""
    dxu = clip_wheels(dxu, lim=12.5 * (1 - 1e-9))
    dxu[1] = np.clip(dxu[1], -w_max, w_max)
    return dxu


def sample_layout(rng, cfg):
    """Starts and goals as in training: 2N points, pairwise >= min_spacing, in the spawn box.

    A copy of ``NavigationEnv._sample_layout`` (this file must stand alone on the testbed);
    tests/test_export.py holds the two to the same output."""
    n = cfg["num_agents"]
    hx, hy = cfg["spawn_half_extent"]
    s2 = cfg["min_spacing"] ** 2
    while True:
        cand = rng.uniform([-hx, -hy], [hx, hy], size=(64 * 2 * n, 2))
        mind = np.full(len(cand), np.inf)
        picked = []
        for _ in range(2 * n):
            ok = np.flatnonzero(mind >= s2)
            if ok.size == 0:
                break
            picked.append(ok[0])
            mind = np.minimum(mind, np.sum((cand - cand[ok[0]]) ** 2, axis=1))
        if len(picked) == 2 * n:
            pts = cand[picked]
            return pts[:n], pts[n:], rng.uniform(-np.pi, np.pi, size=n)


class Fleet:
    """The testbed object plus what the script observes itself (collisions, boundary violations)."""

    def __init__(self, r, cert, clf):
        self.r, self.cert, self.clf = r, cert, clf
        self.collisions = 0
        self.boundary = 0
        self.iterations = 0
        self.x = r.get_poses().copy()  # the testbed's get_poses() returns its live array

    def iterate(self, waypoints):
        """One testbed iteration toward waypoints (2 x N); returns the applied command.

        The certified command is brought within the testbed's limits here (``within_limits``), so
        the testbed applies it as sent and the predictor is fed what the wheels do."""
        dxu = within_limits(self.cert(self.clf(self.x, waypoints), self.x))
        self.r.set_velocities(np.arange(self.x.shape[1]), dxu.copy())
        self.r.step()
        self.iterations += 1
        self.x = self.r.get_poses().copy()
        d = np.linalg.norm(self.x[:2, :, None] - self.x[:2, None, :], axis=0)
        iu = np.triu_indices(self.x.shape[1], 1)
        self.collisions += int(np.sum(d[iu] < ROBOT_DIAMETER))  # the validator's rule: centres within a diameter
        self.boundary += int(np.sum((self.x[0] < ARENA[0]) | (self.x[0] > ARENA[1]) |
                                    (self.x[1] < ARENA[2]) | (self.x[1] > ARENA[3])))
        return dxu

    def idle_power_mW(self, iters):
        """Hardware only: each robot's measured power at rest, averaged over ``iters`` iterations
        (the motion drain's P_0 per robot); None where no power measurement is exposed."""
        n = self.x.shape[1]
        if measured_power_mW(self.r) is None:
            return None
        total = np.zeros(n)
        for _ in range(iters):
            self.r.set_velocities(np.arange(n), np.zeros((2, n)))
            self.r.step()
            self.iterations += 1
            self.x = self.r.get_poses().copy()
            total += np.asarray(measured_power_mW(self.r), dtype=float)
        return total / iters

    def drive_to(self, points, tolerance=0.05, max_iters=3000):
        """Between episodes: bring the robots to the next start positions (2 x N) and stop as soon
        as every one is within ``tolerance``; returns the iterations it took. 5 cm is ``at_pose``'s
        default: the unicycle CLF crawls inside it (about 300 iterations to 5 cm, 1,400 to 3 cm).
        The position check is done here: the classic testbed's ``at_position`` cannot be called
        (it raises NameError)."""
        for k in range(max_iters):
            if np.all(np.linalg.norm(self.x[:2] - points, axis=0) <= tolerance):
                return k
            self.iterate(points)
        return max_iters


def run_episode(fleet, cfg, actor, pred, goals, offset_mW=None):
    n = cfg["num_agents"]
    bat = Battery(cfg, pred, n, offset_mW)
    h = np.zeros((n, actor.hidden))
    lost = np.zeros(n, dtype=bool)
    parked = np.zeros(n, dtype=bool)
    depletions = 0
    steps = 0
    for t in range(cfg["horizon"]):
        x = fleet.x
        disp = goals - x[:2].T
        obs = np.concatenate([x.T, disp], axis=1)
        if cfg["energy_obs"]:
            obs = np.concatenate([obs, bat.level[:, None], np.repeat(bat.level[None], n, axis=0)], axis=1)
        mask = bat.mask(x, t, lost, fleet.clf)
        mask[:, 1:] &= ~(parked | lost)[:, None]  # a parked robot holds its goal
        logits, h = actor.step(obs, h)
        probs = masked_probs(logits, mask) if cfg["use_mask"] else masked_probs(logits, np.ones_like(mask))
        act = np.argmax(probs, axis=1)
        act = np.where(mask[np.arange(n), act], act, 0)  # the safety layer enforces its mask
        wp = clip_waypoints(x[:2].T + cfg["step_size"] * ACTIONS[act], cfg)
        wp = np.where(parked[:, None], goals, wp)  # pushed aside, a parked robot drives back
        wp = np.where(lost[:, None], x[:2].T, wp)  # a spent battery stops the robot where it is
        for _ in range(cfg["substeps"]):
            dxu = fleet.iterate(wp.T)
            bat.drain(dxu[0], dxu[1], measured_power_mW(fleet.r))
        bat.level = np.maximum(bat.level, 0.0)
        new = (bat.level < cfg["b_crit"]) & ~lost
        depletions += int(new.sum())
        lost |= new
        at_goal = np.sum((goals - fleet.x[:2].T) ** 2, axis=1) <= cfg["goal_radius"] ** 2
        parked |= at_goal & ~lost
        steps = t + 1
        if np.all(parked) and not lost.any():
            break
    return {"goal_completion": float(np.mean(parked & ~lost)), "depletion_events": depletions,
            "final_batteries": [round(float(b), 4) for b in bat.level], "steps": steps}


def main():
    cfg, weights = load_policy(os.path.join(HERE, "policy.npz"))
    seed = int(os.environ.get("FLEETBENCH_SEED", "0"))
    episodes = int(os.environ.get("FLEETBENCH_EPISODES", "1"))
    rng = np.random.default_rng(seed)
    n = cfg["num_agents"]
    actor = Actor(weights)
    pred = Predictor(weights, cfg["p_max"])
    layouts = [sample_layout(rng, cfg) for _ in range(episodes)]
    starts, _, theta = layouts[0]
    x0 = np.vstack([starts.T, theta[None]])
    r = robotarium.Robotarium(number_of_robots=n, show_figure=False, initial_conditions=x0, sim_in_real_time=False)
    l = cfg.get("projection_distance", 0.05)  # exports from before environment v2: the classic certificate
    cert = create_unicycle_barrier_certificate_with_boundary(safety_radius=cfg.get("safety_radius", 0.17) - l,
                                                            projection_distance=l)
    fleet = Fleet(r, cert, create_clf_unicycle_position_controller())
    offset = fleet.idle_power_mW(cfg["substeps"]) if cfg["battery_drain"] == "motion" else None
    results, resets = [], []
    for k, (starts, goals, _) in enumerate(layouts):
        if k > 0:
            resets.append(fleet.drive_to(starts.T))
        results.append(run_episode(fleet, cfg, actor, pred, goals, offset))
    r.call_at_scripts_end()
    print(json.dumps({
        "episodes": episodes, "robots": n, "seed": seed,
        "goal_completion": float(np.mean([e["goal_completion"] for e in results])),
        "depletion_events": int(sum(e["depletion_events"] for e in results)),
        "final_batteries": [e["final_batteries"] for e in results],
        "collisions": fleet.collisions, "boundary_violations": fleet.boundary,
        "steps": [e["steps"] for e in results], "reset_iterations": resets, "iterations": fleet.iterations,
    }))


if __name__ == "__main__":
    main()
