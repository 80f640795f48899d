"""A fast RGB frame of one fleet (numpy rasterisation, no plotting library): what the PettingZoo
view's ``render()`` returns in ``rgb_array`` mode and shows in ``human`` mode.

The arena's border carries axis ticks every 0.5 m (longer at whole metres, longest at x = 0 and
y = 0; 100 px per metre). Robots are discs coloured by battery (red at b_crit, green when full;
grey once depleted) with a heading tick; goals are crosses in the robot's colour index; a battery bar per robot runs along
the bottom with the b_crit and b_mask levels marked.
"""

from __future__ import annotations

import numpy as np

PX_PER_M = 100
BAR_H = 40  # battery panel height (pixels)
_PALETTE = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                     [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]], dtype=np.uint8)


def _battery_colour(b: np.ndarray, b_crit: float) -> np.ndarray:
    t = np.clip((b - b_crit) / max(1e-9, 1.0 - b_crit), 0.0, 1.0)[:, None]
    return (np.array([214, 39, 40]) * (1 - t) + np.array([44, 160, 44]) * t).astype(np.uint8)


def rgb_frame(poses: np.ndarray, goals: np.ndarray, battery: np.ndarray, lost: np.ndarray,
              arena: tuple[float, float, float, float], b_crit: float, b_mask: float,
              robot_radius: float = 0.055) -> np.ndarray:
    """[H, W, 3] uint8 for one fleet: poses [N, 3], goals [N, 2], battery [N], lost [N]."""
    x_min, x_max, y_min, y_max = arena
    w, h = int(round((x_max - x_min) * PX_PER_M)), int(round((y_max - y_min) * PX_PER_M))
    img = np.full((h + BAR_H, w, 3), 255, dtype=np.uint8)
    img[[0, h - 1], :] = img[:h, [0, w - 1]] = 0  # arena border
    # axes: ticks on the border every 0.5 m (long at whole metres, x = 0 and y = 0 longest)
    for v in np.arange(np.ceil(x_min * 2) / 2, x_max, 0.5):
        c = int(round((v - x_min) * PX_PER_M))
        ln = 14 if abs(v) < 1e-9 else 9 if abs(v - round(v)) < 1e-9 else 5
        img[:ln, max(c - 1, 0):c + 1] = img[h - ln:h, max(c - 1, 0):c + 1] = 0
    for v in np.arange(np.ceil(y_min * 2) / 2, y_max, 0.5):
        r_ = int(round((y_max - v) * PX_PER_M))
        ln = 14 if abs(v) < 1e-9 else 9 if abs(v - round(v)) < 1e-9 else 5
        img[max(r_ - 1, 0):r_ + 1, :ln] = img[max(r_ - 1, 0):r_ + 1, w - ln:w] = 0
    yy, xx = np.mgrid[0:h, 0:w]
    px = (poses[:, 0] - x_min) * PX_PER_M
    py = (y_max - poses[:, 1]) * PX_PER_M  # image rows grow downwards
    n = len(poses)
    ids = _PALETTE[np.arange(n) % len(_PALETTE)]
    for i in range(n):  # goals first, robots on top (N <= 14 small discs: cheap)
        gx, gy = (goals[i, 0] - x_min) * PX_PER_M, (y_max - goals[i, 1]) * PX_PER_M
        cross = ((np.abs(xx - gx) < 1.5) | (np.abs(yy - gy) < 1.5)) & (np.abs(xx - gx) < 6) & (np.abs(yy - gy) < 6)
        img[:h][cross] = ids[i]
    col = np.where(lost[:, None], np.array([150, 150, 150], dtype=np.uint8), _battery_colour(battery, b_crit))
    r = robot_radius * PX_PER_M
    for i in range(n):
        disc = (xx - px[i]) ** 2 + (yy - py[i]) ** 2 <= r * r
        img[:h][disc] = col[i]
        ring = disc & ((xx - px[i]) ** 2 + (yy - py[i]) ** 2 >= (r - 1.5) ** 2)
        img[:h][ring] = ids[i]
        for s in np.linspace(0, 1.4 * r, 12):  # heading tick
            cx, cy = int(px[i] + s * np.cos(poses[i, 2])), int(py[i] - s * np.sin(poses[i, 2]))
            if 0 <= cx < w and 0 <= cy < h:
                img[cy, cx] = 0
    # battery panel: one bar per robot, with the b_crit and b_mask levels
    bw = max(2, w // max(n, 1))
    for i in range(n):
        top = h + BAR_H - 2 - int(np.clip(battery[i], 0, 1) * (BAR_H - 4))
        img[top:h + BAR_H - 2, i * bw + 1:(i + 1) * bw - 1] = col[i]
    for level, shade in ((b_crit, [214, 39, 40]), (b_mask, [255, 127, 14])):
        row = h + BAR_H - 2 - int(level * (BAR_H - 4))
        img[row, :] = shade
    img[h, :] = 0
    return img
