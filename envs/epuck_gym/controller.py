"""A scripted Braitenberg-style controller that reads only the 8 proximity activations.

It is the "advisor" of the transfer experiments: a callable from a batch of proximity
readings to action probabilities, so it can stand in for a policy trained on the sensors.
"""

from __future__ import annotations

import numpy as np

from epuck_gym.envs.task import ACCELERATE_BOTH, ACCELERATE_LEFT, ACCELERATE_RIGHT, DECELERATE_BOTH, N_ACTIONS

# Sensor indices (ps0..ps7 at −17°, −46°, −90°, −152°, +151°, +90°, +46°, +17°).
_RIGHT = np.array([0, 1, 2])
_LEFT = np.array([7, 6, 5])


class BraitenbergController:
    """Drive forward; when something comes near, turn away from the nearer side.

    Calling it maps proximity activations (0 = nothing in range, 1 = touching) to action
    probabilities: ``(n, 8) -> (n, 5)`` float32 rows summing to 1, or ``(8,) -> (5,)``.
    With nothing near, all the mass is on "accelerate both" (+1 reward per step). As an
    obstacle gets nearer (``urgency`` rising from 0 at ``start`` to 1 at ``full``), mass moves
    to turning away: half on accelerating the outer wheel, half on decelerating both, which
    on average slows the inner wheel while the outer one keeps its speed, even at top speed.

    :param start: weighted activation at which the robot starts turning.
    :param full: weighted activation at which it only turns.
    :param weights: how much each of the front (±17°), diagonal (±46°) and side (±90°)
        sensors counts.
    """

    def __init__(
        self,
        start: float = 0.15,
        full: float = 0.45,
        weights: tuple[float, float, float] = (1.0, 0.9, 0.7),
        decel_share: float = 0.5,
        rear_limit: float = 1.0,
    ):
        if not 0.0 <= start < full:
            raise ValueError(f"need 0 <= start < full, got start={start!r}, full={full!r}")
        self.start = float(start)
        self.full = float(full)
        self.decel_share = float(decel_share)
        self.rear_limit = float(rear_limit)
        self.weights = np.asarray(weights, dtype=np.float64)
        if self.weights.shape != (3,):
            raise ValueError(f"weights must be 3 numbers (front, diagonal, side), got {weights!r}")

    def __call__(self, proximity: np.ndarray) -> np.ndarray:
        prox = np.asarray(proximity, dtype=np.float64)
        single = prox.ndim == 1
        batch = prox[None, :] if single else prox
        if batch.ndim != 2 or batch.shape[1] != 8:
            raise ValueError(f"proximity must have shape (8,) or (n, 8), got {prox.shape}")
        right = (batch[:, _RIGHT] * self.weights).max(axis=1)
        left = (batch[:, _LEFT] * self.weights).max(axis=1)
        urgency = np.clip((np.maximum(left, right) - self.start) / (self.full - self.start), 0.0, 1.0)
        # Something close behind: go forward whatever is ahead.
        urgency = np.where(batch[:, [3, 4]].max(axis=1) > self.rear_limit, 0.0, urgency)
        # Obstacle on the left: speed up the left wheel (turn right), and vice versa.
        turn = np.where(left >= right, ACCELERATE_LEFT, ACCELERATE_RIGHT)
        probs = np.zeros((batch.shape[0], N_ACTIONS), dtype=np.float64)
        rows = np.arange(batch.shape[0])
        probs[rows, ACCELERATE_BOTH] = 1.0 - urgency
        probs[rows, turn] += (1.0 - self.decel_share) * urgency
        probs[rows, DECELERATE_BOTH] += self.decel_share * urgency
        probs = probs.astype(np.float32)
        return probs[0] if single else probs

    def predict(self, proximity: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray | int:
        """Sample an action (or one per row) from the probabilities; most likely one without ``rng``."""
        probs = np.atleast_2d(self(proximity)).astype(np.float64)
        if rng is None:
            actions = probs.argmax(axis=1)
        else:
            u = rng.random((probs.shape[0], 1))
            actions = (probs.cumsum(axis=1) < u).sum(axis=1).clip(0, N_ACTIONS - 1)
        return int(actions[0]) if np.ndim(proximity) == 1 else actions
