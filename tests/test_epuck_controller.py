"""The scripted controllers (Braitenberg, wheel-aware): the advisor contract and that they drive well."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from epuck_gym import BraitenbergController, WheelAwareController, evaluate_fixed_poses


def test_batch_contract():
    ctrl = BraitenbergController()
    prox = np.random.default_rng(0).random((32, 8)).astype(np.float32)
    probs = ctrl(prox)
    assert probs.shape == (32, 5) and probs.dtype == np.float32
    assert np.allclose(probs.sum(axis=1), 1.0)
    assert np.all(probs >= 0.0)
    single = ctrl(prox[3])
    assert single.shape == (5,) and np.array_equal(single, probs[3])
    with pytest.raises(ValueError, match=r"\(8,\) or \(n, 8\)"):
        ctrl(np.zeros((4, 7)))


def test_goes_forward_when_clear_and_turns_away():
    ctrl = BraitenbergController()
    assert ctrl(np.zeros(8))[3] == 1.0
    left_obstacle = np.zeros(8)
    left_obstacle[6] = 0.2  # +46°
    assert ctrl(left_obstacle)[1] == 1.0  # accelerate left motor: turn right
    right_obstacle = np.zeros(8)
    right_obstacle[1] = 0.2
    assert ctrl(right_obstacle)[2] == 1.0
    wall_ahead = np.zeros(8)
    wall_ahead[[0, 7]] = [0.5, 0.45]
    probs = ctrl(wall_ahead)
    assert probs[4] > 0.5 and probs[2] > 0.0  # brake, and turn left away from the nearer right


def test_predict():
    ctrl = BraitenbergController()
    rng = np.random.default_rng(0)
    assert ctrl.predict(np.zeros(8)) == 3
    assert ctrl.predict(np.zeros((3, 8)), rng).tolist() == [3, 3, 3]


def test_drives_well():
    env = gym.make("EpuckProximity-v0")
    ctrl = BraitenbergController()
    rng = np.random.default_rng(0)
    returns, close = [], []
    for seed in range(3):
        _, info = env.reset(seed=seed)
        total, n_close = 0.0, 0
        for _ in range(500):
            _, reward, _, _, info = env.step(ctrl.predict(info["proximity"], rng))
            total += reward
            n_close += info["distances"].min() < 0.1
        returns.append(total)
        close.append(n_close)
    env.close()
    assert np.mean(returns) > 200  # random actions score about -260
    assert np.mean(close) < 40  # of 500 steps


def wall_ahead_at(left_wheel: float, right_wheel: float) -> np.ndarray:
    """A wall near the front, nearer on the right, and the wheel speeds (left, right; / top speed)."""
    return np.array([0.5, 0, 0, 0, 0, 0, 0, 0.45, left_wheel, right_wheel])


def test_wheel_aware_contract():
    ctrl = WheelAwareController()
    obs = np.random.default_rng(0).uniform(-1, 1, (32, 10))
    obs[:, :8] = np.abs(obs[:, :8])
    probs = ctrl(obs)
    assert probs.shape == (32, 5) and probs.dtype == np.float32
    assert np.array_equal(probs.max(axis=1), np.ones(32)) and np.allclose(probs.sum(axis=1), 1.0)  # one-hot
    assert np.array_equal(ctrl(obs[3]), probs[3])
    with pytest.raises(ValueError, match=r"\(10,\) or \(n, 10\)"):
        ctrl(np.zeros((4, 8)))  # the proximity readings alone: it needs the wheel speeds too
    with pytest.raises(ValueError, match="inner_limit"):
        WheelAwareController(inner_limit=1.0)
    with pytest.raises(ValueError, match="no decelerate"):
        WheelAwareController(decelerate=0.5)  # a Braitenberg argument this rule has no use for


def test_wheel_aware_brakes_then_turns_away():
    ctrl = WheelAwareController()
    assert ctrl(wall_ahead_at(1.0, 1.0)).argmax() == 4  # straight at the wall: decelerate both
    assert ctrl(wall_ahead_at(0.25, 0.5)).argmax() == 4  # the inner (left) wheel still drives forward: brake
    assert ctrl(wall_ahead_at(0.0, 0.25)).argmax() == 2  # stopped on the inner side: speed up the outer one
    assert ctrl(wall_ahead_at(-0.5, 0.75)).argmax() == 2  # pivoting away: keep turning
    assert ctrl(wall_ahead_at(-0.5, 1.0)).argmax() == 4  # outer wheel at top speed: brake, then turn again
    assert ctrl(wall_ahead_at(7e-17, 0.25)).argmax() == 2  # a stopped wheel, as float sums of 0.25 steps read it
    # The mirror image: the wall nearer on the left, so the left wheel is the outer one
    mirrored = wall_ahead_at(0.25, 0.0)
    mirrored[[0, 7]] = mirrored[[7, 0]]
    assert ctrl(mirrored).argmax() == 1
    mirrored[8:] = 1.0, 1.0
    assert ctrl(mirrored).argmax() == 4
    # Away from walls it is the Braitenberg rule, whatever the wheels do.
    for reading in (np.zeros(8), np.eye(8)[6] * 0.2, np.eye(8)[1] * 0.2):
        expected = BraitenbergController()(reading).argmax()
        assert ctrl(np.concatenate([reading, [0.5, -0.25]])).argmax() == expected


def test_wheel_aware_drives_well_greedy():
    ctrl = WheelAwareController()
    evaluation = evaluate_fixed_poses(
        "EpuckProximity-v0", lambda obs, info: int(ctrl(info["proximity_and_wheels"]).argmax()), poses=3
    )
    assert evaluation.returns.mean() > 200 and evaluation.returns.min() > 0  # deterministic, no sampling
