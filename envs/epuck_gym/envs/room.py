"""The paper's room (four walls of distinct colours, an off-centre pillar) and pieces for new rooms."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from epuck_gym.envs.core import BaseRoom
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


def build_walls(sim: PyBullet, half_size: float, wall_height: float, wall_thickness: float) -> list[int]:
    """A floor (top face at z = 0) and four walls of distinct colours, inner faces at x, y = ±half_size."""
    h, t, wh = half_size, wall_thickness, wall_height
    outer = h + t
    ids = [sim.create_box((outer + 0.05, outer + 0.05, 0.01), (0.0, 0.0, -0.01), FLOOR_COLOUR)]
    # Walls long enough to close the corners.
    along, across = (outer, 0.5 * t, 0.5 * wh), (0.5 * t, outer, 0.5 * wh)
    ids.append(sim.create_box(across, (h + 0.5 * t, 0.0, 0.5 * wh), WALL_COLOURS["+x"]))
    ids.append(sim.create_box(across, (-h - 0.5 * t, 0.0, 0.5 * wh), WALL_COLOURS["-x"]))
    ids.append(sim.create_box(along, (0.0, h + 0.5 * t, 0.5 * wh), WALL_COLOURS["+y"]))
    ids.append(sim.create_box(along, (0.0, -h - 0.5 * t, 0.5 * wh), WALL_COLOURS["-y"]))
    return ids


def box_clearance(x: float, y: float, center: Sequence[float], half_extents: Sequence[float]) -> float:
    """Signed distance (m) from (x, y) to an axis-aligned rectangle: negative inside it."""
    dx = abs(x - center[0]) - half_extents[0]
    dy = abs(y - center[1]) - half_extents[1]
    if dx > 0.0 or dy > 0.0:
        return float(np.hypot(max(dx, 0.0), max(dy, 0.0)))
    return max(dx, dy)


class Room(BaseRoom):
    """The paper's room: a square centred at the origin, four walls and an off-centre pillar.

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

    @property
    def extent(self) -> float:
        return self.half_size + self.wall_thickness

    def build(self, sim: PyBullet) -> list[int]:
        """Create the floor, the walls and the pillar as static bodies; return their ids."""
        ids = build_walls(sim, self.half_size, self.wall_height, self.wall_thickness)
        ps, wh = self.pillar_half_size, self.wall_height
        ids.append(sim.create_box((ps, ps, 0.5 * wh), (*self.pillar_center, 0.5 * wh), PILLAR_COLOUR))
        return ids

    def clearance(self, x: float, y: float) -> float:
        """Distance (m) from the point (x, y) to the nearest wall face or pillar surface.

        Negative inside the pillar or outside the room.
        """
        wall = self.half_size - max(abs(x), abs(y))
        ps = self.pillar_half_size
        return min(wall, box_clearance(x, y, self.pillar_center, (ps, ps)))

    def overlap_error(self, x: float, y: float, radius: float) -> str:
        cx, cy = self.pillar_center
        return (
            f"pose ({x:.3f}, {y:.3f}) overlaps the pillar: keep the centre more than "
            f"{radius:.3f} m from the square of half-side {self.pillar_half_size} m at ({cx}, {cy})"
        )
