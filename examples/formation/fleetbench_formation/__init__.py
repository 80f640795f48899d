"""Formation assembly as a fleetbench scenario plugin: N robots gather on the slots of a ring.

The same batched, barrier-filtered fleet simulator, battery and masks as navigation; only the
layout differs. Each episode draws a ring centre and rotation; slot spacing is fixed (chord
``slot_spacing``), so the ring grows with N. Robots are assigned to slots in the angular order of
their starts around the centre, so paths do not cross by construction of the assignment.
Registered as formation-n4, formation-n7 and formation-n14 through the entry point in
pyproject.toml.
"""

from dataclasses import dataclass

import numpy as np

from fleetbench.common import ConfigError, need
from fleetbench.scenarios import NavigationConfig, NavigationEnv, register_family, spaced_points

__all__ = ["FormationConfig", "FormationEnv"]


@dataclass(frozen=True)
class FormationConfig(NavigationConfig):
    slot_spacing: float = 0.25  # m between neighbouring slots (chord); > the 0.17 m barrier radius
    min_radius: float = 0.3  # m: the ring's smallest radius (small fleets)
    clearance: float = 0.25  # m between any start and any slot

    def validate(self) -> None:
        super().validate()
        need(self, self.slot_spacing >= 0.2, "slot_spacing", ">= 0.2 (barrier-safe slots)")
        need(self, 0 < self.min_radius < 0.9, "min_radius", "in (0, 0.9)")
        if self.radius() > 0.85:
            raise ConfigError(f"slot_spacing: a ring of {self.num_agents} slots {self.slot_spacing} m apart "
                              f"(radius {self.radius():.2f} m) does not fit the arena")

    def radius(self) -> float:
        n = max(self.num_agents, 2)
        return max(self.min_radius, self.slot_spacing / 2 / np.sin(np.pi / n))


@register_family("formation", FormationConfig)
class FormationEnv(NavigationEnv):
    """Navigation with ring-slot goals: the task term is the distance to the robot's slot."""

    def sample_layout(self, rng: np.random.Generator):
        """A ring (random centre and phase), then starts by greedy acceptance of random candidates
        that keep ``min_spacing`` from each other and ``clearance`` from every slot."""
        cfg, n = self.config, self.num_agents
        r = cfg.radius()
        lo, hi = self.waypoint_box[0] + r, self.waypoint_box[1] - r  # the whole ring inside the waypoint box
        hx, hy = cfg.spawn_half_extent
        while True:
            centre = rng.uniform(lo, hi)
            phase = rng.uniform(0, 2 * np.pi)
            ang = phase + 2 * np.pi * np.arange(n) / n
            slots = centre + r * np.column_stack([np.cos(ang), np.sin(ang)])  # [N, 2], by angle
            cand = rng.uniform([-hx, -hy], [hx, hy], size=(64 * n, 2))
            cand = cand[np.min(np.linalg.norm(cand[:, None] - slots[None], axis=-1), axis=1) >= cfg.clearance]
            starts = spaced_points(cand, n, cfg.min_spacing)
            if starts is None:
                continue
            order = np.argsort(np.arctan2(*(starts - centre).T[::-1]) - phase) if n > 1 else np.arange(1)
            goals = np.empty_like(slots)
            goals[order] = slots  # the k-th robot by angle takes the k-th slot
            return starts, goals, rng.uniform(-np.pi, np.pi, size=n)
