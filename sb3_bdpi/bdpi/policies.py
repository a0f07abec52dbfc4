"""BDPI policies: one softmax actor and an ensemble of N_c critics, each a (Q^A, Q^B) pair."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    FlattenExtractor,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.ensemble import EnsembleMLP, Layer, mlp_t, stacked_forward
from sb3_bdpi.common.torch_layers import CameraCombinedExtractor, RobotCameraCNN

# The actor's logits stay within this range of their maximum: probabilities >= e^-40 / |A|
LOGIT_RANGE = 40.0
# Gradients of the actor's logits below this are zeroed: their products would reach float32's
# denormal range (Adam squares them), and they move no weight at a learning rate of ~1e-4
GRADIENT_FLUSH = 1e-20


def bounded_logits(logits_t: th.Tensor) -> th.Tensor:
    """Logits (|A|, n) raised to at least ``max - LOGIT_RANGE``; the bound is a constant.

    BDPI's CPI target shrinks the probability of a non-greedy action geometrically, as
    (1 - lambda)^k: after ~1,700 updates it falls below float32's smallest normal number
    (1.2e-38), and arithmetic on such denormal numbers is ~90x slower on x86 CPUs (a training
    run slowed from 15 to 2 env steps/s). Probabilities stay at least 4e-18 / |A|, which no
    sampling can tell from zero.
    """
    return th.maximum(logits_t, (logits_t.amax(dim=0, keepdim=True) - LOGIT_RANGE).detach())


def _flush_tiny(grad: th.Tensor) -> th.Tensor:
    return grad.masked_fill(grad.abs() < GRADIENT_FLUSH, 0.0)


class Actor(nn.Module):
    """The policy pi(a|s): features extractor, MLP, softmax (of logits bounded to 40 below their
    maximum, see :func:`bounded_logits`)."""

    def __init__(
        self,
        features_extractor: BaseFeaturesExtractor,
        n_actions: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
    ) -> None:
        super().__init__()
        self.features_extractor = features_extractor
        self.logits = nn.Sequential(*create_mlp(features_extractor.features_dim, n_actions, net_arch, activation_fn))
        self.activation = activation_fn()
        self.native = False  # forwards through the C++ kernels where they apply (set by BDPI's backend)

    @property
    def params(self) -> list[Layer]:
        """(weight, bias) of every layer of the MLP, as ``nn.Linear`` holds them."""
        return [(layer.weight, layer.bias) for layer in self.logits if isinstance(layer, nn.Linear)]

    def forward(self, features: th.Tensor) -> th.Tensor:
        probs = native.forward(self.params, self.activation, features, softmax=True) if self.native else None
        if probs is not None:  # one C++ pass
            return probs
        # Feature-major, (|A|, n): PyTorch's CPU softmax over a short last dimension (a handful
        # of actions) costs ~20x more than over a long leading one
        logits_t = mlp_t(features.t(), self.params, self.activation)
        if logits_t.requires_grad:
            logits_t.register_hook(_flush_tiny)
        return th.softmax(bounded_logits(logits_t), dim=0).t().contiguous()


class CriticEnsemble(nn.Module):
    """N_c critics, each a pair of Q-functions Q^A_i and Q^B_i.

    The two Q-functions of every critic live in two "slots", each slot an :class:`EnsembleMLP`
    holding one Q-function of every critic. ``a_slot`` (0. or 1., a float buffer like every
    entry of the state dict) says which slot currently plays Q^A; BDPI swaps the roles of all
    critics at once, so a swap is a flip of that index, and the parameters (with their optimizer
    state) never move. Only Q^A is ever trained, so the
    parameters of the B slot receive no gradient and the optimizer leaves them untouched.

    The features extractor is shared by all critics (for MLP inputs it has no parameters), and
    with the actor under ``BDPIPolicy(share_features_extractor=True)``.
    """

    def __init__(
        self,
        features_extractor: BaseFeaturesExtractor,
        n_critics: int,
        n_actions: int,
        net_arch: list[int],
        activation_fn: type[nn.Module],
    ) -> None:
        super().__init__()
        self.n_critics = n_critics
        self.features_extractor = features_extractor
        features_dim = features_extractor.features_dim
        self.slots = nn.ModuleList(
            EnsembleMLP(n_critics, features_dim, n_actions, net_arch, activation_fn) for _ in range(2)
        )
        self.register_buffer("a_slot", th.zeros(()))

    def swap(self) -> None:
        """Swap Q^A and Q^B of every critic."""
        self.a_slot.fill_(1.0 - float(self.a_slot))

    @property
    def q_a(self) -> EnsembleMLP:
        return self.slots[int(self.a_slot)]  # type: ignore[return-value]

    @property
    def q_b(self) -> EnsembleMLP:
        return self.slots[1 - int(self.a_slot)]  # type: ignore[return-value]

    def forward(self, features: th.Tensor) -> th.Tensor:
        """Q^A_i(s, .) of every critic i on its own batch: (N_c, B, F) -> (N_c, B, |A|)."""
        return self.q_a(features)

    def forward_a_b(self, features: th.Tensor) -> th.Tensor:
        """Q^A_i(s, .) and Q^B_i(s, .) in one pass: (N_c, B, F) -> (2, N_c, B, |A|), A first."""
        return stacked_forward(features, [self.q_a, self.q_b])


class BDPIPolicy(BasePolicy):
    """
    Policy class for BDPI: a softmax actor and ``n_critics`` critics of two Q-functions each.

    :param observation_space: Observation space
    :param action_space: Action space (Discrete)
    :param lr_schedule: Learning rate schedule of the critics (the actor's is set by the algorithm)
    :param net_arch: Hidden layers, a list shared by actor and critics or a dict
        ``dict(pi=[...], qf=[...])``. Default: one hidden layer of 100 units for both,
        the seed paper's policy network.
    :param activation_fn: Activation function (Tanh, as in the reference implementation)
    :param features_extractor_class: Features extractor to use.
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor.
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
        (``None``: ``dict(fused=True)`` for Adam and AdamW)
    :param n_critics: Number of critics N_c (set by the algorithm from its ``n_critics`` argument)
    :param share_features_extractor: Whether the actor and the critics share one features
        extractor. As in SB3's SAC and TD3, the actor's loss trains it and the critics read its
        features without a gradient. A training step then encodes each batch once for all of
        them, instead of once for the actor and once for the critics: on camera frames about a
        third less work (docs/benchmarks.md, "One shared encoder").
    :param critic_observation_space: What privileged critics read instead of the observation
        (set by the algorithm from its ``critic_obs_key``: an ``info`` entry such as the
        proximity readings); their features extractor is then a flatten of it. ``None``: the
        critics read the observation, as the actor does
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.Tanh,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 16,
        share_features_extractor: bool = False,
        critic_observation_space: spaces.Box | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=normalize_images,
        )
        if not normalize_images and issubclass(features_extractor_class, (RobotCameraCNN, CameraCombinedExtractor)):
            # As SB3 does for NatureCNN: float images in [0, 1] pass the extractor's check
            self.features_extractor_kwargs.update(dict(normalized_image=True))
        if net_arch is None:
            net_arch = [100]
        if isinstance(net_arch, dict):
            unknown = set(net_arch) - {"pi", "qf"}
            if unknown:
                raise ValueError(f"net_arch keys must be 'pi' and 'qf', got unknown keys {sorted(unknown)}")
            actor_arch, critic_arch = list(net_arch.get("pi", [100])), list(net_arch.get("qf", [100]))
        else:
            actor_arch = critic_arch = list(net_arch)
        self.net_arch = net_arch
        self.actor_arch, self.critic_arch = actor_arch, critic_arch
        if optimizer_kwargs is None and optimizer_class in (th.optim.Adam, th.optim.AdamW):
            # One fused kernel per step instead of a dozen small ops per tensor (~10% of a step)
            self.optimizer_kwargs = dict(fused=True)
        self.activation_fn = activation_fn
        self.n_critics = n_critics
        if share_features_extractor and critic_observation_space is not None:
            raise ValueError(
                "share_features_extractor=True needs critics that read the observation, but these read "
                f"{critic_observation_space} (critic_obs_key): the actor and the critics see different inputs"
            )
        self.share_features_extractor = share_features_extractor
        self.critic_observation_space = critic_observation_space
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        n_actions = int(self.action_space.n)
        self.actor = Actor(self.make_features_extractor(), n_actions, self.actor_arch, self.activation_fn)
        if self.critic_observation_space is not None:  # privileged critics: the info entry, flattened
            critic_extractor: BaseFeaturesExtractor = FlattenExtractor(self.critic_observation_space)
        elif self.share_features_extractor:
            critic_extractor = self.actor.features_extractor
        else:
            critic_extractor = self.make_features_extractor()
        self.critic = CriticEnsemble(critic_extractor, self.n_critics, n_actions, self.critic_arch, self.activation_fn)
        # The algorithm updates both learning rates before every training step
        self.actor_optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)
        critic_parameters = [  # a shared extractor is the actor's to train
            param
            for name, param in self.critic.named_parameters()
            if not (self.share_features_extractor and name.startswith("features_extractor."))
        ]
        self.critic_optimizer = self.optimizer_class(critic_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                normalize_images=self.normalize_images,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                n_critics=self.n_critics,
                share_features_extractor=self.share_features_extractor,
                critic_observation_space=self.critic_observation_space,
                lr_schedule=self._dummy_schedule,
            )
        )
        return data

    @property
    def critic_features_trainable(self) -> bool:
        """False when the critics' features extractor has no parameters (e.g. Flatten)."""
        return any(p.requires_grad for p in self.critic.features_extractor.parameters())

    @property
    def actor_features_trainable(self) -> bool:
        """False when the actor's features extractor has no parameters (e.g. Flatten)."""
        return any(p.requires_grad for p in self.actor.features_extractor.parameters())

    def preprocess(self, obs: PyTorchObs) -> PyTorchObs:
        """Observations as the features extractors take them (images scaled to [0, 1], one-hot, ...)."""
        if self.normalize_images and isinstance(obs, th.Tensor) and is_image_space(self.observation_space):
            if obs.dtype == th.float32:  # to() would return the caller's own tensor (or array's memory)
                return obs * (1.0 / 255.0)
            # SB3's obs.float() / 255 allocates twice: scaling the fresh float copy of uint8 frames
            # in place is ~40% cheaper on a training batch of 8,192 camera frames
            return obs.to(th.float32).mul_(1.0 / 255.0)
        return preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)

    def action_probabilities(
        self, obs: PyTorchObs, preprocessed: bool = False, features: th.Tensor | None = None
    ) -> th.Tensor:
        """pi(.|s) for a batch of observations: (n, |A|); ``features``: the actor's extractor's
        output for ``obs``, when the caller has it (:meth:`encode_once`)."""
        if features is None:
            features = self.actor.features_extractor(obs if preprocessed else self.preprocess(obs))
        return self.actor(features)

    def use_native_forward(self, enabled: bool) -> None:
        """Compute the networks' forwards (no gradient) with the C++ kernels where they apply."""
        self.actor.native = enabled
        for slot in self.critic.slots:
            slot.native = enabled

    def critic_features(
        self,
        obs: PyTorchObs,
        preprocessed: bool = False,
        rows: th.Tensor | None = None,
        features: th.Tensor | None = None,
    ) -> th.Tensor:
        """Features of the critics' shared extractor, one batch per critic: (N_c, B, F).

        :param obs: the observations, or with privileged critics what they read (``critic_obs_key``)

        :param rows: each critic's minibatch as indices into ``obs``, (N_c, B), so that every
            distinct observation is encoded once; ``None``: ``obs`` holds the N_c batches in turn
        :param features: the extractor's output for ``obs`` when the caller already has it
            (a shared extractor: the actor's forward); the critics read it without its gradient
        """
        if features is None:
            if not preprocessed and self.critic_observation_space is None:
                obs = self.preprocess(obs)
            elif not preprocessed:  # an info entry: a float vector
                obs = th.as_tensor(obs, device=self.device).float()
            with th.set_grad_enabled(th.is_grad_enabled() and not self.share_features_extractor):
                features = self.critic.features_extractor(obs)
        elif self.share_features_extractor:
            features = features.detach()
        return features[rows] if rows is not None else features.view(self.n_critics, -1, features.shape[-1])

    def encode_once(self, obs: PyTorchObs) -> th.Tensor | None:
        """The shared extractor's features of preprocessed ``obs``, with the actor's gradient, for
        the actor and the critics of one training step; ``None`` when each has its own."""
        return self.actor.features_extractor(obs) if self.share_features_extractor else None

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        probs = self.action_probabilities(observation)
        if deterministic:
            return probs.argmax(dim=-1)
        return th.multinomial(probs, 1).squeeze(-1)


MlpPolicy = BDPIPolicy


class CnnPolicy(BDPIPolicy):
    """BDPI policy for image observations: :class:`BDPIPolicy` with the
    :class:`~sb3_bdpi.common.torch_layers.RobotCameraCNN` features extractor by default, a
    small encoder sized for robot-camera frames on a CPU (pass ``NatureCNN`` for Atari-sized
    screens). Takes the same arguments."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = RobotCameraCNN, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)


class MultiInputPolicy(BDPIPolicy):
    """BDPI policy for Dict observations: :class:`BDPIPolicy` with the
    :class:`~sb3_bdpi.common.torch_layers.CameraCombinedExtractor` features extractor by default
    (SB3's ``CombinedExtractor`` with :class:`CnnPolicy`'s ``RobotCameraCNN`` for image entries;
    pass ``CombinedExtractor`` for SB3's NatureCNN). Takes the same arguments."""

    def __init__(
        self, *args: Any, features_extractor_class: type[BaseFeaturesExtractor] = CameraCombinedExtractor, **kwargs: Any
    ) -> None:
        super().__init__(*args, features_extractor_class=features_extractor_class, **kwargs)
