"""The scripted BraitenbergController: the advisor contract and that it drives well."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from epuck_gym import BraitenbergController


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
