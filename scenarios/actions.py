"""The waypoint action set of navigation and of the scenarios and scripts built on it."""

import numpy as np

__all__ = ["ACTIONS", "ACTION_NAMES", "NUM_ACTIONS"]

#: Waypoint displacement direction per action, global frame: null, up (+y), down, left (-x), right.
ACTIONS = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])
ACTION_NAMES = ("null", "up", "down", "left", "right")
NUM_ACTIONS = 5
