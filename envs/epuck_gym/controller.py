"""A scripted Braitenberg-style controller that reads only the 8 proximity activations.

It is the "advisor" of the transfer experiments: a callable from a batch of proximity
readings to action probabilities, so it can stand in for a policy trained on the sensors.
"""

from __future__ import annotations

import numpy as np

from epuck_gym.envs.task import (
    ACCELERATE_BOTH,
    ACCELERATE_LEFT,
    ACCELERATE_RIGHT,
    DECELERATE_BOTH,
    N_ACTIONS,
)

# Sensor indices (ps0..ps7 at −17°, −46°, −90°, −152°, +151°, +90°, +46°, +17°).
_RIGHT = np.array([0, 1, 2])  # front-right, diagonal right, right
_LEFT = np.array([7, 6, 5])  # front-left, diagonal left, left
_REAR = np.array([3, 4])


class BraitenbergController:
    """Drive forward; when something comes near, turn away from the nearer side.

    Calling it maps proximity activations (0 = nothing in range, 1 = touching; the
    observation of ``EpuckProximity-v0`` and ``info["proximity"]`` of both envs) to action
    probabilities: ``(n, 8) -> (n, 5)`` float32 rows summing to 1, or ``(8,) -> (5,)``.

    With ``near`` the largest weighted activation on the nearer side:

    - ``near < start``, or something close behind: "accelerate both" (+1 per step);
    - ``start <= near <= full``: accelerate the outer wheel (turn away);
    - ``near > full``: accelerate the outer wheel with probability ``1 - decelerate``,
      decelerate both otherwise. Together these slow the inner wheel while the outer one
      keeps its speed, so the robot turns even at top speed; the randomness breaks the
      forward/backward cycles a deterministic rule falls into when facing a wall head-on.

    The robot's wheel speeds are not observed, so the rule is memoryless. Sample actions
    from the probabilities (see :meth:`predict`): the defaults were tuned for sampling.

    :param start: activation at which the robot starts turning (0.1 = 18 cm with 0.2 m rays).
    :param full: activation above which it also brakes (0.25 = 15 cm).
    :param decelerate: probability of "decelerate both" above ``full``.
    :param rear_limit: rear activation above which it drives forward whatever is ahead.
    :param weights: how much the front (±17°), diagonal (±46°) and side (±90°) sensors count.
    """

    def __init__(
        self,
        start: float = 0.1,
        full: float = 0.25,
        decelerate: float = 0.7,
        rear_limit: float = 0.3,
        weights: tuple[float, float, float] = (1.0, 0.9, 0.5),
    ) -> None:
        if not 0.0 <= start < full <= 1.0:
            raise ValueError(f"need 0 <= start < full <= 1, got start={start!r}, full={full!r}")
        if not 0.0 <= decelerate <= 1.0:
            raise ValueError(f"decelerate must be a probability in [0, 1], got {decelerate!r}")
        self.start = float(start)
        self.full = float(full)
        self.decelerate = float(decelerate)
        self.rear_limit = float(rear_limit)
        self.weights = np.asarray(weights, dtype=np.float64)
        if self.weights.shape != (3,):
            raise ValueError(f"weights must be 3 numbers (front, diagonal, side), got {weights!r}")

    def __call__(self, proximity: np.ndarray) -> np.ndarray:
        """Action probabilities for proximity activations of shape (8,) or (n, 8)."""
        prox = np.asarray(proximity, dtype=np.float64)
        if prox.shape[-1:] != (8,) or prox.ndim not in (1, 2):
            raise ValueError(f"proximity must have shape (8,) or (n, 8), got {prox.shape}")
        probs, _, _ = self._rule(prox.reshape(-1, 8))
        return probs[0] if prox.ndim == 1 else probs

    def _rule(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (n, 8) readings: the action probabilities, the turning action (away from the
        nearer side), and where the rule also brakes (``near > full``)."""
        right = (batch[:, _RIGHT] * self.weights).max(axis=1)
        left = (batch[:, _LEFT] * self.weights).max(axis=1)
        near = np.maximum(left, right)
        # Obstacle on the left: speed up the left wheel (turn right), and vice versa.
        turn = np.where(left >= right, ACCELERATE_LEFT, ACCELERATE_RIGHT)
        forward = (near < self.start) | (batch[:, _REAR].max(axis=1) > self.rear_limit)
        brake = ~forward & (near > self.full)
        rows = np.arange(batch.shape[0])
        probs = np.zeros((batch.shape[0], N_ACTIONS), dtype=np.float32)
        probs[rows, ACCELERATE_BOTH] = forward
        probs[rows, turn] = np.where(forward, 0.0, np.where(brake, 1.0 - self.decelerate, 1.0))
        probs[rows, DECELERATE_BOTH] = np.where(brake, self.decelerate, 0.0)
        return probs, turn, brake

    def predict(self, proximity: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray | int:
        """Sample an action per row from the probabilities (the most likely one without ``rng``)."""
        probs = np.atleast_2d(self(proximity))
        if rng is None:
            actions = probs.argmax(axis=1)
        else:
            u = rng.random((probs.shape[0], 1))
            actions = (probs.cumsum(axis=1) <= u).sum(axis=1).clip(0, N_ACTIONS - 1)
        return int(actions[0]) if np.ndim(proximity) == 1 else actions


class WheelAwareController(BraitenbergController):
    """The Braitenberg rule made deterministic near walls by also reading the wheel speeds.

    Calling it maps ``info["proximity_and_wheels"]`` (8 proximity activations, then the left and
    right wheel speeds / top speed, in [−1, 1]) to one-hot action probabilities:
    ``(n, 10) -> (n, 5)`` or ``(10,) -> (5,)``. Give it to BDPI with
    ``advisor_obs_key="proximity_and_wheels"``.

    Where :class:`BraitenbergController` samples "turn away" or "decelerate both" (``near >
    full``), this rule looks at how the robot moves: it decelerates both while the inner wheel
    (on the side it turns towards, away from the wall) still drives forward, then accelerates the
    outer wheel, so the robot stops and pivots away. A greedy policy thus turns instead of cycling
    forward/brake against a wall, which the memoryless rule can only avoid by sampling. Elsewhere
    it is the Braitenberg rule (its ``start``, ``full``, ``rear_limit`` and ``weights``; it takes
    no ``decelerate``).

    :param inner_limit: inner wheel speed (fraction of top speed) at or below which it turns.
    """

    def __init__(self, inner_limit: float = 0.0, **braitenberg_kwargs: float) -> None:
        if "decelerate" in braitenberg_kwargs:
            raise ValueError("WheelAwareController does not sample: it takes no decelerate probability")
        super().__init__(**braitenberg_kwargs)
        if not -1.0 <= inner_limit < 1.0:
            raise ValueError(f"inner_limit must be in [-1, 1) (a wheel speed / top speed), got {inner_limit!r}")
        self.inner_limit = float(inner_limit)

    def __call__(self, proximity_and_wheels: np.ndarray) -> np.ndarray:
        """One-hot action probabilities for observations of shape (10,) or (n, 10)."""
        obs = np.asarray(proximity_and_wheels, dtype=np.float64)
        if obs.shape[-1:] != (10,) or obs.ndim not in (1, 2):
            raise ValueError(
                f"proximity_and_wheels must have shape (10,) or (n, 10) (8 proximity readings, then "
                f"the two wheel speeds), got {obs.shape}"
            )
        batch = obs.reshape(-1, 10)
        probs, turn, brake = self._rule(batch[:, :8])
        rows = np.flatnonzero(brake)  # where the memoryless rule samples turn or brake
        turn = turn[rows]
        outer = np.where(turn == ACCELERATE_LEFT, batch[rows, 8], batch[rows, 9])
        inner = np.where(turn == ACCELERATE_LEFT, batch[rows, 9], batch[rows, 8])
        # At top speed "accelerate outer" changes nothing; braking then also slows the inner
        # wheel further back, and the next step accelerates the outer one again. The wheel
        # speeds are sums of 0.25 steps: a stopped wheel reads within float rounding of 0.
        turning = (inner <= self.inner_limit + 1e-9) & (outer < 1.0 - 1e-9)
        probs[rows] = 0.0
        probs[rows, np.where(turning, turn, DECELERATE_BOTH)] = 1.0
        return probs[0] if obs.ndim == 1 else probs
