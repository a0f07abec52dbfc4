"""epuck_gym reliability: determinism, env checkers, clean close, no leaks, subprocess vec envs."""

from __future__ import annotations

import functools
import gc
import os
import warnings

import gymnasium as gym
import numpy as np
import pybullet as p
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import epuck_gym
from epuck_gym import EpuckEnv

MODES = ("EpuckProximity-v0", "EpuckCamera-v0")


def rollout(env: gym.Env, seed: int, actions: np.ndarray):
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, info["proximity"], info["pose"])]
    for a in actions:
        obs, reward, _, _, info = env.step(int(a))
        out.append((obs, reward, info["proximity"], info["pose"]))
    return out


def assert_same(run_a, run_b):
    for a, b in zip(run_a, run_b, strict=True):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("env_id", MODES)
def test_same_seed_and_actions_give_identical_runs(env_id):
    actions = np.random.default_rng(0).integers(5, size=60)
    env_a, env_b = gym.make(env_id), gym.make(env_id)
    first = rollout(env_a, 7, actions)
    assert_same(first, rollout(env_b, 7, actions))
    # Again in the same env after a pose reset (no scene rebuild).
    rollout(env_a, 3, actions[::-1])
    assert_same(first, rollout(env_a, 7, actions))
    env_a.close()
    env_b.close()


def test_seeded_reset_forgets_the_previous_episode():
    fresh = EpuckEnv()
    fresh.reset(seed=123)
    expected = fresh.step(3)[4]["pose"]
    fresh.close()
    env = EpuckEnv()
    for _ in range(3):  # short episodes that end near the start pose
        env.reset(seed=123)
        pose = env.step(3)[4]["pose"]
        assert np.array_equal(pose, expected)
    env.close()


def test_different_seeds_give_different_starts():
    env = EpuckEnv()
    poses = {tuple(env.reset(seed=s)[1]["pose"]) for s in range(10)}
    assert len(poses) == 10
    env.close()


@pytest.mark.parametrize("env_id", MODES)
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id, render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker must find nothing to complain about
        gym_check_env(env, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("env_id", MODES)
def test_sb3_env_checker(env_id):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id)
    sb3_checker.check_env(env, warn=True)
    env.close()


def test_close_disconnects_and_is_idempotent():
    env = gym.make("EpuckCamera-v0")
    env.reset(seed=0)
    cid = env.unwrapped.client_id
    assert p.getConnectionInfo(cid)["isConnected"] == 1
    env.close()
    assert p.getConnectionInfo(cid)["isConnected"] == 0
    env.close()
    env.unwrapped.close()


def _fd_count() -> int:
    return len(os.listdir("/proc/self/fd"))


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_200_create_close_cycles_leak_nothing():
    def cycle(i: int) -> int:
        env = gym.make(MODES[i % 2])
        env.reset(seed=i)
        env.step(3)
        cid = env.unwrapped.client_id
        env.close()
        assert p.getConnectionInfo(cid)["isConnected"] == 0
        return cid

    gc.collect()  # envs other tests left to the garbage collector free their clients now, not mid-count
    for i in range(10):  # warm up allocator and imports
        cycle(i)
    fds, rss = _fd_count(), _rss_mb()
    ids = {cycle(i) for i in range(200)}
    assert _fd_count() <= fds
    assert _rss_mb() - rss < 20.0  # MB; a leaked scene per cycle would add far more
    assert len(ids) == 1  # each closed client's slot is freed and reused


def test_forgotten_close_is_cleaned_up():
    import gc

    env = EpuckEnv()
    cid = env.client_id
    del env
    gc.collect()
    assert p.getConnectionInfo(cid)["isConnected"] == 0


def test_subproc_vec_env_two_workers():
    vec_env_mod = pytest.importorskip("stable_baselines3.common.vec_env")
    make = functools.partial(gym.make, "epuck_gym:EpuckProximity-v0")
    venv = vec_env_mod.SubprocVecEnv([make, make])
    try:
        venv.seed(0)
        obs = venv.reset()
        assert obs.shape == (2, 8) and obs.dtype == np.float32
        for _ in range(5):
            obs, rewards, dones, infos = venv.step(np.array([3, 1]))
        assert rewards.shape == (2,)
        assert all(info["proximity"].shape == (8,) for info in infos)
        assert infos[0]["pose"][0] != infos[1]["pose"][0]
    finally:
        venv.close()


def test_epuck_gym_exports():
    assert epuck_gym.EpuckEnv is EpuckEnv
    assert callable(epuck_gym.BraitenbergController())
