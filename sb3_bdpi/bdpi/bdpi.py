"""Bootstrapped Dual Policy Iteration (BDPI) as a Stable-Baselines3 off-policy algorithm."""

from __future__ import annotations

import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import update_learning_rate

try:  # stable-baselines3 >= 2.6; get_schedule_fn is deprecated there
    from stable_baselines3.common.utils import FloatSchedule as as_schedule
except ImportError:  # pragma: no cover
    from stable_baselines3.common.utils import get_schedule_fn as as_schedule

from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.optim import step_function
from sb3_bdpi.bdpi.policies import BDPIPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_bdpi.bdpi.regression import EnsembleRegression, SoftmaxRegression
from sb3_bdpi.bdpi.targets import actor_target, cpi_weights, critic_target, policy_shaping
from sb3_bdpi.common.advisor import check_advice, is_spec, make_advisor
from sb3_bdpi.common.buffers import AdvisedDictReplayBuffer, AdvisedReplayBuffer
from sb3_bdpi.common.imports import import_object
from sb3_bdpi.common.memory import keep_freed_memory

SelfBDPI = TypeVar("SelfBDPI", bound="BDPI")
ACTOR_UPDATES = ("sequential", "joint")


class BDPI(OffPolicyAlgorithm):
    """
    Bootstrapped Dual Policy Iteration (BDPI)

    Paper: https://arxiv.org/abs/1903.04193 (ECML 2019); transfer settings from Plisnier et al.
    (2019), "Transfer Learning Across Simulated Robots With Different Sensors".
    One actor and ``n_critics`` off-policy critics, each a pair of Q-functions trained with
    Aggressive Bootstrapped Clipped DQN; the actor follows the critics' greedy policies with
    Conservative Policy Iteration. Default hyperparameters are the seed paper's settings for
    the proximity-sensor robot (16 critics, N_t = 1, alpha = 0.2, lambda = 0.05, 20 epochs,
    batch 256, buffer 50,000, learning rate 1e-4, one hidden layer of 100 units).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: The critics' optimizer learning rate, it can be a function
        of the current progress remaining (from 1 to 0)
    :param actor_learning_rate: The actor's optimizer learning rate (constant or schedule);
        ``None`` uses ``learning_rate``
    :param buffer_size: size of the replay buffer, shared by all critics
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
        (actions are sampled from the actor from the first step, never uniformly)
    :param batch_size: Minibatch size of each critic; every critic gets its own minibatch
    :param gamma: the discount factor (not stated by the paper; 0.99)
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many training epochs (sample, critic and actor updates) to do after each rollout
        (see ``train_freq``). Set to ``-1`` means to do as many as steps done in the environment during the rollout.
    :param n_critics: Number of critics N_c, each a pair of Q-functions Q^A and Q^B
    :param n_critic_iterations: N_t, iterations of (swap Q^A and Q^B, compute the target, fit Q^A)
        per training epoch
    :param critic_alpha: alpha of the critic update (Eq. 1), how far the target of the taken action
        moves towards r + gamma V(s'). Not an optimizer learning rate.
    :param actor_lambda: lambda of the actor's Conservative Policy Iteration step (Eq. 4), how far the
        actor moves towards each critic's greedy policy. Not an optimizer learning rate.
    :param critic_epochs: Gradient steps fitting each Q^A to its target, per iteration
    :param actor_epochs: Gradient steps fitting the actor to its target, per CPI step (see ``actor_update``)
    :param actor_update: How the actor follows the N_c critics. ``"sequential"`` (the paper's rule): the
        CPI step (Eq. 4) is applied N_c times, critic after critic, each on that critic's minibatch
        with the target computed from the actor as the previous fit left it, each fitted for
        ``actor_epochs`` steps. ``"joint"``: the N_c targets are computed from the same actor and
        fitted together, once, for ``actor_epochs`` steps (a cheaper approximation: N_c times fewer
        optimizer steps on the actor, and each state moves by at most one CPI step per epoch).
        ``None`` (the default) is ``"sequential"``, except for models saved before this argument
        existed, which were trained with the joint update and keep it when loaded.
    :param advisor: Source policy for transfer by policy shaping (Plisnier et al., 2019): a callable
        mapping a batch of privileged observations (n, ...) to action probabilities (n, n_actions),
        an SB3 model or policy, a path to a saved ``.zip``, a ``"module:attr"`` string or a dict spec
        (see :func:`sb3_bdpi.common.advisor.make_advisor`). ``None``: plain BDPI.
    :param advisor_obs_key: The ``info`` entry that feeds the advisor, for the state being acted in
    :param acting_advice: Transfer at acting time: sample executed actions from
        pi * pi_src / (pi . pi_src) instead of pi
    :param learning_advice: Transfer at learning time, the paper's ``tl`` in [0, 1]: weight of the
        shaped policy in the actor's target (Eq. 5). 0 gives the plain BDPI actor update.
    :param replay_buffer_class: Replay buffer class to use. If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
        at a cost of more complexity.
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
        (``net_arch``, ``activation_fn``, ``features_extractor_class``, ...)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: BDPIPolicy

    def __init__(
        self,
        policy: str | type[BDPIPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-4,
        actor_learning_rate: float | Schedule | None = None,
        buffer_size: int = 50_000,
        learning_starts: int = 256,
        batch_size: int = 256,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        n_critics: int = 16,
        n_critic_iterations: int = 1,
        critic_alpha: float = 0.2,
        actor_lambda: float = 0.05,
        critic_epochs: int = 20,
        actor_epochs: int = 20,
        actor_update: str | None = None,
        advisor: Any = None,
        advisor_obs_key: str = "proximity",
        acting_advice: bool = True,
        learning_advice: float = 0.0,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if actor_update is None:
            # load() builds the model without setup, then restores what was saved: a model saved
            # before actor_update existed was trained with the joint update, and goes on with it
            actor_update = "sequential" if _init_setup_model else "joint"
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau=1.0,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            policy_kwargs=dict(policy_kwargs or {}),  # a copy: _setup_model adds n_critics to it
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,  # checked below, with a clearer message
            support_multi_env=True,
        )
        if getattr(self, "action_space", None) is not None and not isinstance(self.action_space, spaces.Discrete):
            raise ValueError(
                f"BDPI needs a Discrete action space, got {self.action_space}. "
                "Box, MultiDiscrete and MultiBinary actions are not supported: BDPI's actor is a "
                "categorical distribution and its critics take an argmax over actions."
            )
        if getattr(self, "action_space", None) is not None and int(self.action_space.start) != 0:
            raise ValueError(
                f"BDPI needs Discrete actions numbered from 0, got {self.action_space}: the actor's "
                "outputs are actions 0..n-1. Shift the env's actions with a gymnasium ActionWrapper."
            )
        self.actor_learning_rate = actor_learning_rate
        self.n_critics = n_critics
        self.n_critic_iterations = n_critic_iterations
        self.critic_alpha = critic_alpha
        self.actor_lambda = actor_lambda
        self.critic_epochs = critic_epochs
        self.actor_epochs = actor_epochs
        self.actor_update = actor_update
        self.advisor = advisor
        self.advisor_obs_key = advisor_obs_key
        self.acting_advice = acting_advice
        self.learning_advice = learning_advice
        # Set when a loaded model was trained with an advisor that could not be saved
        self.unsaved_advisor: str | None = None
        # A bad advisor is an error when building a model; on load (no setup here) it is stated
        # instead, so that a deployed policy loads without its lab-only advisor.
        self._strict_advisor = _init_setup_model
        self._check_hyperparameters()

        if advisor is None and learning_advice > 0 and _init_setup_model:
            warnings.warn(
                f"learning_advice={learning_advice} has no effect without an advisor (the advice is uniform, "
                "which leaves the actor's target unchanged): pass advisor=... or set learning_advice=0",
                stacklevel=2,
            )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self.policy_kwargs["n_critics"] = self.n_critics
        for key in ("features_extractor_class", "activation_fn"):
            # A "module:attr" string, as a zoo YAML file can carry it
            if isinstance(self.policy_kwargs.get(key), str):
                self.policy_kwargs[key] = import_object(self.policy_kwargs[key])
        if self.replay_buffer_class is None:
            # Advice is stored with every transition, so that an advisor can be (re)attached later
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.replay_buffer_class = AdvisedDictReplayBuffer if dict_obs else AdvisedReplayBuffer
        elif not issubclass(self.replay_buffer_class, (AdvisedReplayBuffer, AdvisedDictReplayBuffer)):
            raise ValueError(
                f"BDPI stores the advisor's advice with each transition: replay_buffer_class must subclass "
                f"AdvisedReplayBuffer or AdvisedDictReplayBuffer (sb3_bdpi.common.buffers), "
                f"got {self.replay_buffer_class.__name__}"
            )
        super()._setup_model()
        lr = self.learning_rate if self.actor_learning_rate is None else self.actor_learning_rate
        self.actor_lr_schedule = as_schedule(lr)
        saved_advice = getattr(self, "_last_advice", None)  # set by load(): the advice of _last_obs
        try:
            self._attach_advisor(self.advisor)
            self._last_advice = saved_advice  # load(force_reset=False) goes on with it (load() drops
            # it where another advisor is given)
        except (ImportError, OSError, ValueError, TypeError) as error:
            if self._strict_advisor:
                raise
            warnings.warn(
                f"the saved advisor {self.advisor!r} could not be restored ({error}); predict() works "
                "without it, and training needs model.set_advisor(...) first",
                stacklevel=2,
            )
            self.unsaved_advisor, self.advisor = f"{self.advisor!r} (not restored: {error})", None
            self._attach_advisor(None)

    # ----------------------------------------------------------------------------------------
    # Transfer: the advisor
    # ----------------------------------------------------------------------------------------
    def set_advisor(self, advisor: Any) -> None:
        """Attach (or, with ``None``, remove) the advisor, e.g. after loading a model whose
        advisor was a Python object that could not be saved.

        :param advisor: anything ``advisor`` accepts in the constructor, or ``None``
        """
        self._attach_advisor(advisor)
        self.unsaved_advisor = None

    def _attach_advisor(self, advisor: Any) -> None:
        advise = make_advisor(advisor) if advisor is not None else None
        advisor_actions, n_actions = getattr(advise, "n_actions", None), int(self.action_space.n)  # type: ignore[union-attr]
        if advisor_actions is not None and advisor_actions != n_actions:
            raise ValueError(f"the advisor has {advisor_actions} actions, the env has {n_actions}")
        self.advisor, self._advise = advisor, advise
        self._last_advice: np.ndarray | None = None

    def advice(self, infos: list[dict[str, Any]]) -> np.ndarray:
        """The advisor's action probabilities for the states whose infos are given: (n, n_actions).

        Without an advisor the advice is uniform, which leaves policy shaping and the actor's
        target unchanged.
        """
        n_actions = int(self.action_space.n)  # type: ignore[union-attr]
        if self._advise is None:
            return np.full((len(infos), n_actions), 1.0 / n_actions, dtype=np.float32)
        key = self.advisor_obs_key
        for info in infos:
            if key not in info:
                raise KeyError(
                    f"the advisor reads info[{key!r}], but the env's info has no such entry "
                    f"(keys present: {sorted(info)}); set advisor_obs_key to one of them"
                )
        privileged = np.stack([np.asarray(info[key]) for info in infos])
        return check_advice(self._advise(privileged), len(infos), n_actions)

    def advised_action_probabilities(self, observation: Any, infos: list[dict[str, Any]]) -> np.ndarray:
        """pi * pi_src / (pi . pi_src) for a batch of observations and their infos (lab use;
        ``predict`` never consults the advisor)."""
        obs_tensor, _ = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            probs = self.policy.action_probabilities(obs_tensor)
            advice = th.as_tensor(self.advice(infos), device=probs.device)
            return policy_shaping(probs, advice).cpu().numpy()

    def _check_hyperparameters(self) -> None:
        """Reject hyperparameters BDPI cannot run with (at construction, and again at learn())."""
        _check_arguments(
            buffer_size=self.buffer_size,
            batch_size=self.batch_size,
            gamma=self.gamma,
            n_critics=self.n_critics,
            n_critic_iterations=self.n_critic_iterations,
            critic_alpha=self.critic_alpha,
            actor_lambda=self.actor_lambda,
            critic_epochs=self.critic_epochs,
            actor_epochs=self.actor_epochs,
            actor_update=self.actor_update,
            learning_advice=self.learning_advice,
            policy_kwargs=self.policy_kwargs,
        )

    def _check_advisor_present(self) -> None:
        if self.unsaved_advisor is not None and self._advise is None:
            raise ValueError(
                f"this model was trained with an advisor that could not be saved ({self.unsaved_advisor}). "
                "Re-attach it with model.set_advisor(advisor), or call model.set_advisor(None) to go on "
                "training without advice."
            )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        self._check_advisor_present()
        self._check_hyperparameters()  # again: they may have been changed since, or on load
        if self._last_advice is None or len(self._last_advice) != self.n_envs:
            self._last_obs = None  # reset the env: the advice needs the infos of the first states
        env_reset = reset_num_timesteps or self._last_obs is None  # what super() resets the env on
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_reset:  # new first states (a new env after set_env, too): their advice
            self._last_advice = self.advice(self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
        return result

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        replay_buffer.stage_advice(self._last_advice)  # type: ignore[attr-defined]  # advice of s_t
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # The state now acted in: a done env has already been reset, its info is in reset_infos
        reset_infos = self.env.unwrapped.reset_infos  # type: ignore[union-attr]
        self._last_advice = self.advice(
            [reset_infos[i] if done else info for i, (done, info) in enumerate(zip(dones, infos))]
        )

    # ----------------------------------------------------------------------------------------
    # Acting
    # ----------------------------------------------------------------------------------------
    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        # BDPI's critics are off-policy: actions come from the actor from the very first step,
        # there is no uniform warm-up and no epsilon.
        assert self._last_obs is not None, "self._last_obs was not set"
        obs_tensor, _ = self.policy.obs_to_tensor(self._last_obs)
        with th.no_grad():
            probs = self.policy.action_probabilities(obs_tensor)
            if self._advise is not None and self.acting_advice:  # transfer at acting time (Eq. 3)
                probs = policy_shaping(probs, th.as_tensor(self._last_advice, device=probs.device))
        actions = th.multinomial(probs, 1).squeeze(-1).cpu().numpy()
        return actions, actions

    # ----------------------------------------------------------------------------------------
    # Learning
    # ----------------------------------------------------------------------------------------
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.critic_optimizer)
        update_learning_rate(self.policy.actor_optimizer, self.actor_lr_schedule(self._current_progress_remaining))

        for _ in range(gradient_steps):
            # Every critic i gets its own minibatch b_i, all drawn from the shared buffer
            data, advice = self.replay_buffer.sample_with_advice(  # type: ignore[union-attr]
                self.n_critics * batch_size, env=self._vec_normalize_env
            )
            per_critic = (self.n_critics, batch_size, 1)
            actions = data.actions.long().view(per_critic)
            rewards = data.rewards.view(per_critic)
            dones = data.dones.view(per_critic)  # 0 on time-limit truncation: it bootstraps

            # Images are scaled (and discrete observations one-hot encoded) once for every network
            obs, next_obs = self.policy.preprocess(data.observations), self.policy.preprocess(data.next_observations)
            critic_loss, q_a = self._train_critics(obs, next_obs, actions, rewards, dones)
            actor_loss, entropy, agreement = self._train_actor(obs, q_a, advice.view(q_a.shape))

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates)
        self.logger.record("train/critic_loss", critic_loss)
        self.logger.record("train/actor_loss", actor_loss)
        self.logger.record("train/entropy", entropy)
        self.logger.record("train/q_mean", q_a.mean().item())
        self.logger.record("train/actor_learning_rate", self.actor_lr_schedule(self._current_progress_remaining))
        if self._advise is not None:
            self.logger.record("train/advice_agreement", agreement)

    def _train_critics(
        self,
        obs: Any,
        next_obs: Any,
        actions: th.Tensor,
        rewards: th.Tensor,
        dones: th.Tensor,
    ) -> tuple[float, th.Tensor]:
        """N_t iterations of: swap Q^A and Q^B, target (Eq. 1-2), fit Q^A for ``critic_epochs``."""
        critic, policy = self.policy.critic, self.policy
        optimizer_step = step_function(policy.critic_optimizer)  # = critic_optimizer.step(), leaner
        trainable = policy.critic_features_trainable  # False for e.g. Flatten: features never change
        with th.no_grad():
            features, next_features = policy.critic_features(obs, True), policy.critic_features(next_obs, True)
        q_next = None
        for iteration in range(self.n_critic_iterations):
            critic.swap()
            with th.no_grad():  # the target of this iteration, from Q^A_k and Q^B_k (Eq. 1-2)
                if trainable and iteration > 0:  # the extractor has learnt since
                    features, next_features = policy.critic_features(obs, True), policy.critic_features(next_obs, True)
                if q_next is None or trainable:
                    q_next = critic.forward_a_b(next_features)  # (2, N_c, B, |A|): Q^A, Q^B on s'
                else:  # Q^A is the last iteration's Q^B, not trained since: only Q^B (just fitted) is new
                    q_next = th.stack([q_next[1], critic.q_b(next_features)])
                target = critic_target(critic(features), q_next, actions, rewards, dones, self.gamma, self.critic_alpha)
                target_t = target.transpose(1, 2)  # feature-major, as the critics compute
            for p in critic.q_b.parameters():  # only Q^A learns; Adam skips parameters without gradient
                p.grad = None
            fused_loss = (
                None
                if trainable
                else native.fit_ensemble(
                    critic.q_a.params,
                    critic.q_a.activation,
                    features,
                    target,
                    policy.critic_optimizer,
                    self.critic_epochs,
                )
            )
            if fused_loss is not None:  # the same fit in C++ (sb3_bdpi.bdpi.native)
                loss = th.tensor(fused_loss)
                continue
            # Each critic fits its own MSE; their sum keeps every critic's gradient its own
            regression = EnsembleRegression(critic.q_a.params, critic.q_a.activation, target_t.contiguous())
            for epoch in range(self.critic_epochs):
                last = epoch == self.critic_epochs - 1
                if trainable:  # through the shared features extractor too
                    critic.features_extractor.zero_grad(set_to_none=True)
                    features = policy.critic_features(obs, True)
                loss, grad_x = regression.gradients(features.detach().transpose(1, 2), trainable, with_loss=last)
                if trainable:
                    features.backward(grad_x.transpose(1, 2))
                optimizer_step()
        with th.no_grad():
            q_a = critic(policy.critic_features(obs, True) if trainable else features)
        return loss.item() / self.n_critics, q_a

    def _train_actor(self, obs: Any, q_a: th.Tensor, advice: th.Tensor) -> tuple[float, float, float]:
        """CPI towards every critic's greedy policy, each on its own batch (Eq. 4; Eq. 5 with
        learning-time advice, ``advice`` being pi_src of the replayed states).

        ``actor_update="sequential"``: for i = 1..N_c, the target on b_i is computed from the actor
        as fitted towards critics 1..i-1, then fitted for ``actor_epochs`` steps. ``"joint"``: the
        N_c targets come from the same actor and are fitted together, in one regression.
        """
        n_critics, batch, n_actions = q_a.shape
        policy, actor = self.policy, self.policy.actor
        trainable = policy.actor_features_trainable  # False for a parameter-free extractor
        with th.no_grad():
            features = actor.features_extractor(obs)
            agreement = float("nan")  # logged with an advisor only: a forward less without
            if self._advise is not None:
                same = actor(features).argmax(dim=-1) == advice.view(-1, n_actions).argmax(dim=-1)
                agreement = same.float().mean().item()
        n_groups = n_critics if self.actor_update == "sequential" else 1
        fused = (
            None
            if trainable
            else native.fit_cpi(  # the whole update in C++ (sb3_bdpi.bdpi.native)
                actor.params,
                actor.activation,
                features,
                q_a.view(n_groups, -1, n_actions),
                advice.view(n_groups, -1, n_actions),
                cpi_weights(self.actor_lambda, self.learning_advice),
                policy.actor_optimizer,
                self.actor_epochs,
            )
        )
        loss = self._train_actor_pytorch(obs, features, q_a, advice, n_groups) if fused is None else fused[0]
        with th.no_grad():
            probs = actor(actor.features_extractor(obs) if trainable else features)
            entropy = -(probs * th.log(probs.clamp_min(1e-12))).sum(dim=-1).mean().item()
        return loss, entropy, agreement

    def _train_actor_pytorch(
        self, obs: Any, features: th.Tensor, q_a: th.Tensor, advice: th.Tensor, n_groups: int
    ) -> float:
        """:meth:`_train_actor`'s update as tensor operations, group after group (one group of
        all critics for the joint update); returns the mean of the groups' last losses."""
        n_critics, batch, n_actions = q_a.shape
        actor = self.policy.actor
        trainable = self.policy.actor_features_trainable
        per_group = n_critics // n_groups
        losses = []
        for group in range(n_groups):  # critic after critic (sequential), or all at once (joint)
            critics = slice(group * per_group, (group + 1) * per_group)
            rows = slice(critics.start * batch, critics.stop * batch)
            group_obs, group_features = _rows(obs, rows), features[rows]
            with th.no_grad():  # the actor as the previous groups' fits left it
                if trainable and group > 0:
                    group_features = actor.features_extractor(group_obs)
                pi = actor(group_features).view(per_group, batch, n_actions)
                target = actor_target(pi, q_a[critics], self.actor_lambda, advice[critics], self.learning_advice)
            target_t = target.view(-1, n_actions).t().contiguous()
            losses.append(self._fit_actor_pytorch(group_obs, group_features, target_t).item())
        return float(np.mean(losses))

    def _fit_actor_pytorch(self, obs: Any, features: th.Tensor, target_t: th.Tensor) -> th.Tensor:
        """The actor's fit as tensor operations (any features extractor, network or optimizer)."""
        policy, actor = self.policy, self.policy.actor
        trainable = policy.actor_features_trainable
        regression = SoftmaxRegression(actor.params, actor.activation, target_t)
        optimizer_step = step_function(policy.actor_optimizer)  # = actor_optimizer.step(), leaner
        for epoch in range(self.actor_epochs):
            if trainable:
                actor.features_extractor.zero_grad(set_to_none=True)
                features = actor.features_extractor(obs)
            loss, grad_x = regression.gradients(
                features.detach().t(), trainable, with_loss=epoch == self.actor_epochs - 1
            )
            if trainable:
                features.backward(grad_x.t())
            optimizer_step()
        return loss

    def learn(
        self: SelfBDPI,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "BDPI",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfBDPI:
        if self.device.type == "cpu":  # ~10% faster training, see sb3_bdpi.common.memory
            keep_freed_memory()
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _excluded_save_params(self) -> list[str]:
        # _last_advice is saved with _last_obs, so that load(force_reset=False) continues the env
        excluded = [*super()._excluded_save_params(), "actor_lr_schedule", "_advise", "_strict_advisor"]
        if not is_spec(self.advisor):
            excluded.append("advisor")  # a Python object: saved as a description (unsaved_advisor)
        return excluded

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfBDPI],
        path: Any,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfBDPI:
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if "advisor" in kwargs:  # the saved advice came from the saved advisor: the env restarts
            model._last_advice = None
        return model

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        unsaved = self.unsaved_advisor
        if self.advisor is not None and not is_spec(self.advisor):
            self.unsaved_advisor = f"{type(self.advisor).__name__} object"
        try:
            super().save(path, exclude, include)
        finally:
            self.unsaved_advisor = unsaved

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.actor_optimizer", "policy.critic_optimizer"], []


def _check_arguments(**kwargs: Any) -> None:
    """Reject hyperparameters BDPI cannot run with, saying what is allowed."""

    def positive_int(name: str) -> None:
        value = kwargs[name]
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")

    for name in (
        "buffer_size",
        "batch_size",
        "n_critics",
        "n_critic_iterations",
        "critic_epochs",
        "actor_epochs",
    ):
        positive_int(name)
    if kwargs["batch_size"] > kwargs["buffer_size"]:
        raise ValueError(
            f"batch_size ({kwargs['batch_size']}) is larger than buffer_size ({kwargs['buffer_size']}): "
            "each critic's minibatch must fit in the replay buffer"
        )
    if kwargs["actor_update"] not in ACTOR_UPDATES:
        raise ValueError(f"actor_update must be one of {ACTOR_UPDATES}, got {kwargs['actor_update']!r}")
    for name in ("critic_alpha", "actor_lambda"):
        value = kwargs[name]
        if not 0.0 < float(value) <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {value!r}")
    if not 0.0 <= float(kwargs["learning_advice"]) <= 1.0:
        raise ValueError(f"learning_advice (the paper's tl) must be in [0, 1], got {kwargs['learning_advice']!r}")
    if not 0.0 <= float(kwargs["gamma"]) <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {kwargs['gamma']!r}")
    policy_kwargs = kwargs["policy_kwargs"] or {}
    if "n_critics" in policy_kwargs and policy_kwargs["n_critics"] != kwargs["n_critics"]:
        raise ValueError(
            "Set the number of critics with BDPI(n_critics=...), not policy_kwargs['n_critics'] "
            f"(got n_critics={kwargs['n_critics']} and policy_kwargs n_critics={policy_kwargs['n_critics']})"
        )


def _rows(obs: Any, rows: slice) -> Any:
    """Rows of a batch of (preprocessed) observations, a tensor or a dict of tensors."""
    return {key: value[rows] for key, value in obs.items()} if isinstance(obs, dict) else obs[rows]
