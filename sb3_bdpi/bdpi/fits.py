"""The two regressions of a BDPI training step, in two implementations with one interface.

- :class:`PyTorchFits`, the reference: autograd and ``optimizer.step()``, for any network,
  features extractor, optimizer and device. It reads as the papers write the fits.
- :class:`NativeFits`: the same fits in C++ (:mod:`sb3_bdpi.bdpi.native`) where the kernels
  cover the networks (one hidden layer, Tanh or ReLU, a parameter-free features extractor,
  plain Adam, float32 on the CPU), the reference elsewhere. ``tests/test_native.py`` checks
  that both end in the same networks and optimizer states.

BDPI's ``backend`` argument picks one (:func:`make_fits`).
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th

from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.targets import actor_target, cpi_weights

if TYPE_CHECKING:
    from sb3_bdpi.bdpi.policies import BDPIPolicy

BACKENDS = ("auto", "native", "pytorch")


def critic_loss(q_a: th.Tensor, target: th.Tensor) -> th.Tensor:
    """Each critic's mean squared error to its target (N_c, B, |A|), summed over critics: the
    sum keeps every critic's gradient its own."""
    return (q_a - target).square().mean(dim=(1, 2)).sum()


def actor_loss(pi: th.Tensor, target: th.Tensor) -> th.Tensor:
    """Mean squared error between the actor's probabilities and its CPI targets."""
    return (pi - target).square().mean()


class PyTorchFits:
    """The reference fits: autograd and ``optimizer.step()``."""

    name = "pytorch"
    # Whether a fit's first epoch uses the forward its target was made from (the caller then makes
    # it with gradients): one forward less per fit, the same update
    critic_takes_forward = actor_takes_forward = True

    def __init__(self, policy: BDPIPolicy) -> None:
        self.policy = policy

    def fit_critics(
        self,
        obs: Any,
        target: th.Tensor,
        epochs: int,
        rows: th.Tensor | None = None,
        q_a: th.Tensor | None = None,
    ) -> float:
        """Fit every Q^A_i to its target (N_c, B, |A|) for ``epochs`` steps; the last epoch's loss.

        :param rows: each critic's minibatch as indices into ``obs`` (N_c, B), or ``None`` if
            ``obs`` holds the N_c minibatches in turn (see ``BDPIPolicy.critic_features``)
        :param q_a: Q^A(s, .) as the target was made from it, with its graph, for the first epoch
        """
        policy, optimizer = self.policy, self.policy.critic_optimizer
        for epoch in range(epochs):
            if epoch > 0 or q_a is None or not q_a.requires_grad:
                q_a = policy.critic(policy.critic_features(obs, True, rows))
            loss = critic_loss(q_a, target)
            optimizer.zero_grad(set_to_none=True)  # Q^B gets no gradient, so Adam leaves it alone
            loss.backward()
            optimizer.step()
        return loss.item()

    def fit_actor(
        self,
        obs: Any,
        q_a: th.Tensor,
        advice: th.Tensor,
        actor_lambda: float,
        learning_advice: float,
        epochs: int,
        n_groups: int,
        rows: th.Tensor | None = None,
        pi: th.Tensor | None = None,
    ) -> float:
        """The actor's CPI update towards every critic (Eq. 4-5), ``n_groups`` groups of critics
        one after the other (N_c groups: the sequential update, 1: the joint one); the mean of
        the groups' last-epoch losses.

        :param q_a: Q^A_i(s, .) of every critic on its own batch, (N_c, B, |A|)
        :param advice: pi_src of the same states, (N_c, B, |A|)
        :param rows: each critic's minibatch as indices into ``obs`` (N_c, B), or ``None``
        :param pi: pi(.|obs) before the update, with its graph, for the first epoch of the joint
            update (one group)
        """
        policy, optimizer = self.policy, self.policy.actor_optimizer
        n_actions = q_a.shape[-1]
        rows_per_group = q_a.shape[0] * q_a.shape[1] // n_groups
        q_groups, advice_groups = q_a.view(n_groups, -1, n_actions), advice.view(n_groups, -1, n_actions)

        def probabilities(group: int) -> th.Tensor:
            if rows is None:  # obs holds the groups' rows in turn
                return policy.action_probabilities(
                    _rows(obs, slice(group * rows_per_group, (group + 1) * rows_per_group)), True
                )
            return policy.action_probabilities(obs, True)[rows.view(n_groups, -1)[group]]  # each distinct state once

        reuse = n_groups == 1 and pi is not None and pi.requires_grad
        losses = []
        for group in range(n_groups):
            if reuse:  # the caller's forward, of the joint update's only group
                pi_group = pi if rows is None else pi[rows.view(-1)]
            else:
                pi_group = probabilities(group)  # the actor as the previous groups' fits left it
            target = actor_target(
                pi_group.detach(), q_groups[group], actor_lambda, advice_groups[group], learning_advice
            )
            for epoch in range(epochs):
                if epoch > 0:  # the first epoch's forward is the one the target was made from
                    pi_group = probabilities(group)
                loss = actor_loss(pi_group, target)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
            losses.append(loss.item())
        return float(np.mean(losses))


class NativeFits(PyTorchFits):
    """The fits in C++ where the kernels cover them, the reference elsewhere.

    :param strict: raise if a fit is not covered (``backend="native"``), instead of saying so
        once and training that part with the reference (``backend="auto"``)
    """

    name = "native"

    def __init__(self, policy: BDPIPolicy, strict: bool = False) -> None:
        super().__init__(policy)
        critic, actor = policy.critic, policy.actor
        self.critic_gap = native.unsupported(
            critic.q_a.params, critic.q_a.activation, critic.features_extractor, policy.critic_optimizer
        )
        self.actor_gap = native.unsupported(
            actor.params, actor.activation, actor.features_extractor, policy.actor_optimizer
        )
        gaps = [f"the {part}: {gap}" for part, gap in (("critics", self.critic_gap), ("actor", self.actor_gap)) if gap]
        if gaps and strict:
            raise ValueError(f"backend='native': the C++ kernels do not cover {'; '.join(gaps)}")
        if gaps:
            warnings.warn(
                f"BDPI trains with the PyTorch reference where the C++ kernels do not cover the model "
                f"({'; '.join(gaps)}): slower, same results",
                RuntimeWarning,
                stacklevel=4,
            )
        policy.use_native_forward(True)
        # The kernels make their own forwards; a part they do not cover is fitted by the reference
        self.critic_takes_forward, self.actor_takes_forward = self.critic_gap is not None, self.actor_gap is not None

    def fit_critics(
        self,
        obs: Any,
        target: th.Tensor,
        epochs: int,
        rows: th.Tensor | None = None,
        q_a: th.Tensor | None = None,
    ) -> float:
        if self.critic_gap is None:
            policy = self.policy
            with th.no_grad():
                features = policy.critic_features(obs, True, rows)
            q_net = policy.critic.q_a
            loss = native.fit_ensemble(
                q_net.params, q_net.activation, features, target, policy.critic_optimizer, epochs
            )
            if loss is not None:  # None before Adam's first step, which creates its state
                return loss
        return super().fit_critics(obs, target, epochs, rows, q_a)

    def fit_actor(
        self,
        obs: Any,
        q_a: th.Tensor,
        advice: th.Tensor,
        actor_lambda: float,
        learning_advice: float,
        epochs: int,
        n_groups: int,
        rows: th.Tensor | None = None,
        pi: th.Tensor | None = None,
    ) -> float:
        if self.actor_gap is None:
            actor, n_actions = self.policy.actor, q_a.shape[-1]
            with th.no_grad():
                features = actor.features_extractor(obs)
                features = features if rows is None else features[rows.view(-1)]
            result = native.fit_cpi(
                actor.params,
                actor.activation,
                features,
                q_a.view(n_groups, -1, n_actions),
                advice.view(n_groups, -1, n_actions),
                cpi_weights(actor_lambda, learning_advice),
                self.policy.actor_optimizer,
                epochs,
            )
            if result is not None:
                return result[0]
        return super().fit_actor(obs, q_a, advice, actor_lambda, learning_advice, epochs, n_groups, rows, pi)


def make_fits(backend: str, policy: BDPIPolicy) -> PyTorchFits:
    """The fits of ``backend``: ``"auto"`` (C++ where it covers the model and a compiler is
    there, else the reference, saying why once; silently the reference for a trainable
    features extractor, which the kernels never cover), ``"native"`` (C++ or an error),
    ``"pytorch"``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    policy.use_native_forward(False)
    if backend == "pytorch":
        return PyTorchFits(policy)
    if policy.device.type != "cpu":
        if backend == "native":
            raise ValueError(f"backend='native' runs on the CPU, the model is on {policy.device}")
        return PyTorchFits(policy)
    if backend == "auto" and policy.critic_features_trainable and policy.actor_features_trainable:
        # The kernels never cover a trainable encoder (a CNN): the reference is the implementation
        # there, so nothing is compiled and there is nothing to warn about
        return PyTorchFits(policy)
    if native.library() is None:
        if backend == "native":
            raise ValueError(f"backend='native': the C++ kernels are unavailable ({native.unavailable_reason()})")
        return PyTorchFits(policy)
    return NativeFits(policy, strict=backend == "native")


def _rows(obs: Any, rows: slice) -> Any:
    """Rows of a batch of (preprocessed) observations, a tensor or a dict of tensors."""
    return {key: value[rows] for key, value in obs.items()} if isinstance(obs, dict) else obs[rows]
