"""Advisors: source policies that map privileged observations to action probabilities.

An advisor is anything callable on a batch of privileged observations ``(n, ...)`` returning
action probabilities ``(n, n_actions)``. :func:`make_advisor` also builds one from

- an SB3 model or policy object with a discrete action distribution (BDPI: the actor's
  probabilities; PPO/A2C: the policy's distribution; DQN/QR-DQN: greedy one-hot, or a
  Boltzmann distribution of Q with a ``temperature``);
- a saved SB3 ``.zip`` (the policy is rebuilt from the file, whatever algorithm saved it);
- a ``"module:attr"`` string naming a callable, or a class/factory to call (for instance
  ``"epuck_gym:BraitenbergController"``);
- a dict spec, which a zoo YAML file or ``-params`` can carry:
  ``{"path": "source.zip", "temperature": 0.1}`` or
  ``{"callable": "epuck_gym:BraitenbergController", "kwargs": {"start": 0.1}}``.

Specs (strings and dicts) are saved with the model and resolved again on load; a path is saved
absolute, so a model loaded from another directory is advised by the file it was trained with.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file

from sb3_bdpi.common.imports import import_object

AdviceFn = Callable[[np.ndarray], Any]
AdvisorSpec = str | dict


def is_spec(advisor: Any) -> bool:
    """True for advisors given as a plain string or dict, which can be saved and resolved again."""
    return isinstance(advisor, (str, dict, os.PathLike))


def _is_path(advisor: str) -> bool:
    return advisor.endswith(".zip") or os.path.exists(advisor)


def anchored(advisor: Any) -> Any:
    """The advisor with a ``.zip`` path made absolute, so that a saved model refers to the same file
    wherever it is loaded from (a relative path would be resolved against the new working directory)."""
    if isinstance(advisor, os.PathLike) or (isinstance(advisor, str) and _is_path(advisor)):
        return os.path.abspath(advisor)
    if isinstance(advisor, dict) and isinstance(advisor.get("path"), (str, os.PathLike)):
        return {**advisor, "path": os.path.abspath(advisor["path"])}
    return advisor


def make_advisor(advisor: Any) -> AdviceFn:
    """Resolve an advisor (callable, SB3 model or policy, ``.zip`` path, or spec) to a callable."""
    if isinstance(advisor, os.PathLike):
        advisor = os.fspath(advisor)
    if isinstance(advisor, dict):
        return _from_dict(advisor)
    if isinstance(advisor, str):
        if _is_path(advisor):
            return PolicyAdvisor(load_policy(advisor))
        return _from_import(advisor, {})
    if isinstance(advisor, BaseAlgorithm):
        return PolicyAdvisor(advisor.policy)
    if isinstance(advisor, BasePolicy):
        return PolicyAdvisor(advisor)
    if callable(advisor):
        return advisor
    raise TypeError(
        "advisor must be a callable (n, ...) -> (n, n_actions), an SB3 model or policy, a path to a "
        f"saved .zip, a 'module:attr' string or a dict spec; got {type(advisor).__name__}"
    )


def _from_dict(spec: dict) -> AdviceFn:
    known = {"path", "callable", "kwargs", "temperature"}
    unknown = set(spec) - known
    if unknown or ("path" in spec) == ("callable" in spec):
        raise ValueError(
            f"an advisor dict needs exactly one of 'path' or 'callable' (and optionally 'kwargs', "
            f"'temperature'); got keys {sorted(spec)}"
        )
    if "path" in spec:
        return PolicyAdvisor(load_policy(spec["path"]), temperature=spec.get("temperature"))
    return _from_import(spec["callable"], dict(spec.get("kwargs") or {}))


def _from_import(target: str, kwargs: dict[str, Any]) -> AdviceFn:
    if ":" not in target:
        raise ValueError(
            f"advisor string {target!r} is neither a path to a saved model (.zip) nor a 'module:attr' import path"
        )
    obj = import_object(target)
    # A class or a factory function builds the advisor; an object that is already callable is it
    if inspect.isclass(obj) or (inspect.isfunction(obj) and kwargs):
        obj = obj(**kwargs)
    elif kwargs:
        raise ValueError(f"advisor {target!r} is not a class or factory, it takes no kwargs (got {kwargs})")
    return make_advisor(obj) if not inspect.isfunction(obj) else obj


def load_policy(path: str, device: str | th.device = "cpu") -> BasePolicy:
    """Rebuild the policy saved in an SB3 ``.zip``, whatever algorithm saved it."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"advisor model {path!r} does not exist")
    data, params, _ = load_from_zip_file(path, device=device)
    if data is None or "policy_class" not in data or "policy" not in params:
        raise ValueError(f"{path!r} is not a saved Stable-Baselines3 model (no policy in the file)")
    policy_kwargs = dict(data.get("policy_kwargs") or {})
    if "n_critics" in data and "n_critics" not in policy_kwargs:  # BDPI keeps it out of policy_kwargs
        policy_kwargs["n_critics"] = data["n_critics"]
    if data.get("critic_observation_space") is not None:  # privileged critics: their input's shape
        policy_kwargs["critic_observation_space"] = data["critic_observation_space"]
    policy = data["policy_class"](data["observation_space"], data["action_space"], lambda _: 0.0, **policy_kwargs)
    policy.load_state_dict(params["policy"])
    return policy.to(device).eval()


class PolicyAdvisor:
    """Action probabilities of an SB3 policy with a discrete action space.

    :param policy: the source policy
    :param temperature: for Q-value policies (DQN, QR-DQN), ``None`` gives the greedy one-hot
        policy and a positive value a Boltzmann (softmax) distribution of Q / temperature
    """

    def __init__(self, policy: BasePolicy, temperature: float | None = None) -> None:
        if not isinstance(policy.action_space, spaces.Discrete):
            raise ValueError(f"an advisor needs a Discrete action space, the policy has {policy.action_space}")
        if temperature is not None and not temperature > 0:
            raise ValueError(f"temperature must be > 0 (or None for greedy), got {temperature!r}")
        self.policy = policy
        self.temperature = temperature
        self.n_actions = int(policy.action_space.n)

    @th.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        space = self.policy.observation_space
        if isinstance(space, spaces.Box) and len(space.shape) == 1 and np.shape(obs)[-1:] != space.shape:
            raise ValueError(
                f"the advisor's policy observes vectors of shape {space.shape}, it was fed shape "
                f"{np.shape(obs)[-1:]}: set advisor_obs_key to the info entry that holds what it was trained on"
            )
        obs_tensor, _ = self.policy.obs_to_tensor(obs)
        return self.probabilities(obs_tensor).cpu().numpy()

    def probabilities(self, obs: Any) -> th.Tensor:
        policy = self.policy
        if hasattr(policy, "action_probabilities"):  # BDPI
            return policy.action_probabilities(obs)
        if isinstance(policy, ActorCriticPolicy):  # PPO, A2C
            return policy.get_distribution(obs).distribution.probs
        q_values = _q_values(policy, obs)
        if self.temperature is None:
            return th.nn.functional.one_hot(q_values.argmax(dim=-1), self.n_actions).float()
        return th.softmax(q_values / self.temperature, dim=-1)


def _q_values(policy: BasePolicy, obs: Any) -> th.Tensor:
    q_net = getattr(policy, "q_net", None) or getattr(policy, "quantile_net", None)
    if q_net is None:
        raise ValueError(
            f"cannot get action probabilities from a {type(policy).__name__}: supported are BDPI, "
            "actor-critic (PPO, A2C) and Q-value (DQN, QR-DQN) policies"
        )
    q = q_net(obs)
    return q.mean(dim=1) if q.dim() == 3 else q  # QR-DQN: (n, n_quantiles, n_actions)


def check_advice(advice: Any, n: int, n_actions: int) -> np.ndarray:
    """Validate an advisor's output for ``n`` states and return rows that sum to one."""
    advice = np.asarray(advice, dtype=np.float32)
    if advice.shape != (n, n_actions):
        if advice.ndim == 2 and advice.shape[0] == n:
            raise ValueError(
                f"the advisor returned probabilities for {advice.shape[1]} actions, the env has {n_actions}"
            )
        raise ValueError(
            f"the advisor must return an array of shape (n, n_actions) = {(n, n_actions)}, got {advice.shape}"
        )
    if not np.isfinite(advice).all():
        raise ValueError(f"the advisor returned non-finite values (NaN or inf): {advice}")
    if (advice < 0).any():
        raise ValueError(f"the advisor returned negative probabilities: {advice}")
    totals = advice.sum(axis=1, keepdims=True)
    if (totals <= 0).any():
        raise ValueError(f"the advisor returned an all-zero row, which advises nothing: {advice}")
    return advice / totals
