"""Privileged critics: critics that read an ``info`` entry instead of the observation.

BDPI deploys its actor alone; the critics only exist to train it. A camera learner's critics
can therefore read, in the lab, what the deployed robot will not have (the proximity readings
the env puts in ``info``), as asymmetric actor-critic methods do (Pinto et al., 2018): the
reward's consequences are then learned from the readings that show them, and the actor, which
still sees only the camera, is trained towards those critics' greedy actions.

:class:`InfoObservations` keeps ``info[key]`` of the states being acted in, so that each stored
transition gets the entry of its state s and of the state s' it reached.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces


def info_entries(infos: list[dict[str, Any]], key: str, reader: str, argument: str) -> np.ndarray:
    """``info[key]`` of every info, stacked: (n, ...); a missing entry is named with the keys present.

    :param reader: who reads it, for the error ("the advisor reads", "the critics read")
    :param argument: the argument that names the key, for the error
    """
    for info in infos:
        if key not in info:
            raise KeyError(
                f"{reader} info[{key!r}], but the env's info has no such entry "
                f"(keys present: {sorted(info)}); set {argument} to one of them"
            )
    return np.stack([np.asarray(info[key]) for info in infos])


def states_now(dones: np.ndarray, infos: list[dict[str, Any]], reset_infos: list[dict[str, Any]]) -> list[dict]:
    """The infos of the states now acted in: a done env was reset, its info is in ``reset_infos``."""
    return [reset_infos[i] if done else info for i, (done, info) in enumerate(zip(dones, infos))]


class InfoObservations:
    """``info[key]`` of the states now acted in, one row per env.

    :param key: the ``info`` entry the critics read
    """

    def __init__(self, key: str) -> None:
        self.key = key
        self.current: np.ndarray | None = None  # info[key] of the states now acted in, (n_envs, ...)

    def read(self, infos: list[dict[str, Any]]) -> np.ndarray:
        """``info[key]`` of every info, stacked: (n, ...) float32."""
        return info_entries(infos, self.key, "the critics read", "critic_obs_key").astype(np.float32, copy=False)

    def space(self, infos: list[dict[str, Any]]) -> spaces.Box:
        """The Box the critics take, from the infos of one reset."""
        shape = self.read(infos).shape[1:]
        return spaces.Box(-np.inf, np.inf, shape, np.float32)

    def start(self, reset_infos: list[dict[str, Any]]) -> None:
        """The envs were reset: their first states."""
        self.current = self.read(reset_infos)

    def step(
        self, dones: np.ndarray, infos: list[dict[str, Any]], reset_infos: list[dict[str, Any]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The envs stepped: ``info[key]`` of the states acted in and of the states reached (a done
        env's last info is its final state's), then the states now acted in (a done env was reset)."""
        assert self.current is not None, "start() first"
        acted_in, reached = self.current, self.read(infos)
        self.current = reached.copy()  # the states reached, where the env did not restart
        done = np.flatnonzero(dones)
        if len(done):
            self.current[done] = self.read([reset_infos[i] for i in done])
        return acted_in, reached

    def fits(self, n_envs: int) -> bool:
        """Whether the entries held are those of ``n_envs`` current states (else the envs restart)."""
        return self.current is not None and len(self.current) == n_envs
