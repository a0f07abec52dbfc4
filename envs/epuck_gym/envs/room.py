"""The square room: a floor, four walls of distinct colours and an off-centre pillar."""

from __future__ import annotations

import numpy as np

from epuck_gym.pybullet import PyBullet

# One colour per wall so that a camera image tells which wall (hence which heading) it sees.
WALL_COLOURS: dict[str, tuple[float, float, float, float]] = {
    "+x": (0.85, 0.15, 0.15, 1.0),  # red
    "+y": (0.15, 0.65, 0.2, 1.0),  # green
    "-x": (0.15, 0.3, 0.85, 1.0),  # blue
    "-y": (0.95, 0.8, 0.1, 1.0),  # yellow
}
PILLAR_COLOUR = (0.75, 0.2, 0.75, 1.0)  # magenta
FLOOR_COLOUR = (0.55, 0.55, 0.55, 1.0)  # mid grey


class Room:
    """A square room centred at the origin.

    The inner wall faces are at x, y = ±``half_size``: four walls of 2·half_size = 1 m by default,
    as in the paper. The pillar is an axis-aligned square prism placed off centre (the paper
    gives neither its size nor its place).

    :param half_size: distance from the centre to each wall's inner face (m).
    :param wall_height: wall and pillar height (m); tall enough to fill the robot camera's view.
    :param wall_thickness: wall thickness (m).
    :param pillar_center: (x, y) of the pillar's centre (m).
    :param pillar_half_size: half the pillar's side (m).
    """

    def __init__(
        self,
        half_size: float = 0.5,
        wall_height: float = 0.2,
        wall_thickness: float = 0.02,
        pillar_center: tuple[float, float] = (0.15, 0.1),
        pillar_half_size: float = 0.05,
    ) -> None:
        self.half_size = float(half_size)
        self.wall_height = float(wall_height)
        self.wall_thickness = float(wall_thickness)
        self.pillar_center = (float(pillar_center[0]), float(pillar_center[1]))
        self.pillar_half_size = float(pillar_half_size)
        self.body_ids: list[int] = []

    def build(self, sim: PyBullet) -> None:
        """Create the floor (top face at z = 0), the walls and the pillar as static bodies."""
        h, t, wh = self.half_size, self.wall_thickness, self.wall_height
        outer = h + t
        ids = [sim.create_box((outer + 0.05, outer + 0.05, 0.01), (0.0, 0.0, -0.01), FLOOR_COLOUR)]
        # Walls long enough to close the corners.
        along, across = (outer, 0.5 * t, 0.5 * wh), (0.5 * t, outer, 0.5 * wh)
        ids.append(sim.create_box(across, (h + 0.5 * t, 0.0, 0.5 * wh), WALL_COLOURS["+x"]))
        ids.append(sim.create_box(across, (-h - 0.5 * t, 0.0, 0.5 * wh), WALL_COLOURS["-x"]))
        ids.append(sim.create_box(along, (0.0, h + 0.5 * t, 0.5 * wh), WALL_COLOURS["+y"]))
        ids.append(sim.create_box(along, (0.0, -h - 0.5 * t, 0.5 * wh), WALL_COLOURS["-y"]))
        ps = self.pillar_half_size
        ids.append(sim.create_box((ps, ps, 0.5 * wh), (*self.pillar_center, 0.5 * wh), PILLAR_COLOUR))
        self.body_ids = ids

    def clearance(self, x: float, y: float) -> float:
        """Distance (m) from the point (x, y) to the nearest wall face or pillar surface.

        Negative inside the pillar or outside the room.
        """
        wall = self.half_size - max(abs(x), abs(y))
        # Distance to an axis-aligned square (signed: negative inside).
        dx = abs(x - self.pillar_center[0]) - self.pillar_half_size
        dy = abs(y - self.pillar_center[1]) - self.pillar_half_size
        outside = float(np.hypot(max(dx, 0.0), max(dy, 0.0)))
        pillar = outside if (dx > 0.0 or dy > 0.0) else max(dx, dy)
        return min(wall, pillar)
