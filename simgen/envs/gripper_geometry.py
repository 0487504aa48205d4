"""The parallel-jaw gripper's geometry in its grasp frame, shared by the simulator and by planners.

Grasp frame (the frame an action gives in the world):

- origin: the tool centre point (TCP), midway between the two finger pads, 1 cm behind the
  fingertips;
- z: the approach direction, from the gripper toward the object (a top-down grasp has z = -world z);
- y: the closing axis; the fingers' inner faces sit at y = ±width / 2;
- x = y × z, across the fingers.

The shapes are boxes, close to a Franka hand's (8 cm stroke, 5 cm fingers, a 20 cm wide hand), so
a planner can test a candidate grasp against an observed cloud with exactly the volumes the
simulator collides. Units: metres.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class GripperGeometry:
    """Boxes of the palm and the two fingers, in the grasp frame.

    Attributes:
        max_opening: the largest distance between the finger pads (the stroke), metres.
        finger_length: along z, from the palm to the fingertip.
        finger_width: along x.
        finger_thickness: along y.
        tip_beyond_tcp: how far the fingertips reach past the TCP along z.
        palm_extents: (x, y, z) full extents of the palm box, which sits right behind the fingers.
    """

    max_opening: float = 0.08
    finger_length: float = 0.05
    finger_width: float = 0.02
    finger_thickness: float = 0.01
    tip_beyond_tcp: float = 0.01
    palm_extents: tuple[float, float, float] = (0.04, 0.20, 0.04)

    @property
    def palm_center(self) -> np.ndarray:
        """(3,) centre of the palm box in the grasp frame."""
        finger_base = self.tip_beyond_tcp - self.finger_length
        return np.array([0.0, 0.0, finger_base - self.palm_extents[2] / 2])

    def finger_center(self, width: float, side: int) -> np.ndarray:
        """(3,) centre of the finger on ``side`` (+1: +y, -1: -y) when the pads are ``width`` apart."""
        if side not in (1, -1):
            raise ValueError(f"side must be +1 or -1, got {side!r}")
        y = side * (width / 2 + self.finger_thickness / 2)
        return np.array([0.0, y, self.tip_beyond_tcp - self.finger_length / 2])

    @property
    def finger_half_extents(self) -> np.ndarray:
        return np.array([self.finger_width, self.finger_thickness, self.finger_length]) / 2

    def boxes(self, width: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(centre (3,), half extents (3,))] of palm, +y finger and -y finger at opening ``width``."""
        return [
            (self.palm_center, np.asarray(self.palm_extents, float) / 2),
            (self.finger_center(width, 1), self.finger_half_extents),
            (self.finger_center(width, -1), self.finger_half_extents),
        ]

    def points_inside(self, points_in_grasp: np.ndarray, width: float, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: which points (N, 3), given in the grasp frame, lie inside any box grown by ``margin``."""
        inside = np.zeros(len(points_in_grasp), dtype=bool)
        for centre, half in self.boxes(width):
            inside |= np.all(np.abs(points_in_grasp - centre) <= half + margin, axis=1)
        return inside


#: The gripper of every environment unless configured otherwise.
FRANKA_LIKE = GripperGeometry()
