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

from sb3_bdpi.bdpi.fits import BACKENDS, PyTorchFits, make_fits
from sb3_bdpi.bdpi.masks import critic_masks, masked_rows
from sb3_bdpi.bdpi.policies import BDPIPolicy, CnnPolicy, MlpPolicy, MultiInputPolicy
from sb3_bdpi.bdpi.targets import critic_target
from sb3_bdpi.common.augment import holds_images, shift_images
from sb3_bdpi.common.buffers import AdvisedDictReplayBuffer, AdvisedReplayBuffer
from sb3_bdpi.common.fading import Share, current, fading
from sb3_bdpi.common.imports import import_object
from sb3_bdpi.common.memory import keep_freed_memory
from sb3_bdpi.common.privileged import InfoObservations
from sb3_bdpi.common.transfer import Transfer

SelfBDPI = TypeVar("SelfBDPI", bound="BDPI")
ACTOR_UPDATES = ("sequential", "joint")
CRITIC_SAMPLINGS = ("auto", "independent", "bootstrap", "masks")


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
    :param batch_size: Minibatch size of each critic; every critic gets its own minibatch, drawn
        with replacement as SB3 draws minibatches (so it may exceed what the buffer holds)
    :param gamma: the discount factor (not stated by the paper; 0.99)
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many training epochs (sample, critic and actor updates) to do after each rollout
        (see ``train_freq``). Set to ``-1`` means to do as many as steps done in the environment during the rollout.
    :param n_steps: Only 1 (the default), which SB3's other off-policy algorithms also take: BDPI's
        critics are off-policy, and an uncorrected n-step return would learn the value of the
        behaviour policy (with acting-time transfer, the advisor's); any other value is refused
    :param n_critics: Number of critics N_c, each a pair of Q-functions Q^A and Q^B
    :param critic_sampling: How the critics' minibatches are drawn. ``"independent"`` (the
        papers'): every critic samples its own ``batch_size`` transitions from the buffer.
        ``"bootstrap"``: one minibatch of ``batch_size`` transitions per training epoch, and
        every critic a bootstrap resample of it (``batch_size`` rows drawn with replacement), as
        Bootstrapped DQN shares one minibatch among its heads: each distinct observation is
        encoded once for all critics, N_c times fewer frames through a CNN, at the price of less
        independent critics (they share most of their samples). ``"auto"`` (the default):
        ``"bootstrap"`` when the critics' or the actor's features extractor has parameters (a
        CNN, where encoding frames is most of the step), ``"independent"`` otherwise (MLPs on vectors).
        ``"masks"`` (Bootstrapped DQN's per-head masks, beyond the papers): one minibatch as
        ``"bootstrap"``, and every critic resamples only the transitions its Bernoulli(1/2) mask
        admits, fixed per stored transition (:mod:`sb3_bdpi.bdpi.masks`): each critic learns from
        its own half of the buffer over the whole run, at the bootstrap step's cost
    :param n_critic_iterations: N_t, iterations of (swap Q^A and Q^B, compute the target, fit Q^A)
        per training epoch
    :param critic_alpha: alpha of the critic update (Eq. 1), how far the target of the taken action
        moves towards r + gamma V(s'). Not an optimizer learning rate.
    :param advantage_learning: beta in [0, 1) of advantage learning (Bellemare et al., 2016;
        beyond the paper, 0 by default): the critic target of a taken action is lowered by beta
        times its gap to the greedy action's value, which widens the action gaps the critics
        must resolve and keeps their greedy actions (``sb3_bdpi.bdpi.targets.critic_target``)
    :param actor_lambda: lambda of the actor's Conservative Policy Iteration step (Eq. 4), how far the
        actor moves towards each critic's greedy policy. Not an optimizer learning rate.
    :param critic_epochs: Gradient steps fitting each Q^A to its target, per iteration
    :param actor_epochs: Gradient steps fitting the actor to its target, per CPI step (see ``actor_update``)
    :param actor_update: How the actor follows the N_c critics (Eq. 4-5). ``"joint"`` (the default):
        the N_c CPI targets, each on its critic's minibatch, are computed from the same actor and
        fitted together for ``actor_epochs`` steps. ``"sequential"`` (the papers' rule): the CPI
        step is applied critic after critic, each target computed from the actor as the previous
        fit left it, each fitted for ``actor_epochs`` steps (N_c times the actor's optimizer steps).
        Joint is the default by measurement: on CartPole-v1 (3 seeds x 50,000 steps) its
        evaluations after 25,000 steps average 454 against 407, and it trains faster
        (docs/benchmarks.md).
    :param backend: Which implementation fits the networks: ``"auto"`` (the C++ kernels of
        :mod:`sb3_bdpi.bdpi.native` where they cover the model, compiled at the first ``learn()``;
        the PyTorch reference elsewhere, saying so once), ``"native"`` (the kernels, or an error
        naming what they do not cover), ``"pytorch"`` (the reference: autograd and
        ``optimizer.step()``, any network, device or optimizer). Both compute the same update.
    :param advisor: Source policy for transfer by policy shaping (Plisnier et al., 2019): a callable
        mapping a batch of privileged observations (n, ...) to action probabilities (n, n_actions),
        an SB3 model or policy, a path to a saved ``.zip``, a ``"module:attr"`` string or a dict spec
        (see :func:`sb3_bdpi.common.advisor.make_advisor`). ``None``: plain BDPI.
    :param advisor_obs_key: The ``info`` entry that feeds the advisor, for the state being acted in
    :param acting_advice: Transfer at acting time: sample executed actions from
        pi * pi_src / (pi . pi_src) instead of pi
    :param learning_advice: Transfer at learning time, the paper's ``tl`` in [0, 1]: weight of the
        shaped policy in the actor's target (Eq. 5). 0 gives the plain BDPI actor update. A
        ``(start, end)`` pair fades it linearly over training, so that the critics' greedy
        actions take over the actor's target (or a callable of ``progress_remaining``)
    :param advised_episodes: With ``acting_advice``, the share of episodes acted with advice;
        the others the learner acts alone, as it will once deployed, and their states are
        stored with the advisor's advice all the same, so that learning-time transfer labels the
        learner's own mistakes (as DAgger does) and the critics learn what they cost. Drawn per
        episode and env; a ``(start, end)`` pair fades it linearly over training. 1: every
        episode advised (the paper's acting-time transfer)
    :param critic_obs_key: The ``info`` entry the critics read instead of the observation, or
        ``None`` (the paper's critics, which see what the actor sees). The critics only train the
        actor, and only the actor is deployed, so in the lab they may read what the deployed
        robot lacks: a camera learner's critics then learn what the walls cost from the
        proximity readings (``"proximity"``), where from the frames they had not (docs/results.md).
        Stored with each transition for s and s' (:mod:`sb3_bdpi.common.privileged`)
    :param image_shift: Up to how many pixels training moves every replayed image observation: a
        random shift in ``[-image_shift, image_shift]`` per sample along each axis (DrQ's
        augmentation, :mod:`sb3_bdpi.common.augment`); 0 (the default): the frames as stored.
        Deployment and acting see the frames unchanged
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
        n_steps: int = 1,
        n_critics: int = 16,
        critic_sampling: str = "auto",
        n_critic_iterations: int = 1,
        critic_alpha: float = 0.2,
        advantage_learning: float = 0.0,
        actor_lambda: float = 0.05,
        critic_epochs: int = 20,
        actor_epochs: int = 20,
        actor_update: str = "joint",
        backend: str = "auto",
        advisor: Any = None,
        advisor_obs_key: str = "proximity",
        acting_advice: bool = True,
        learning_advice: Share = 0.0,
        advised_episodes: Share = 1.0,
        critic_obs_key: str | None = None,
        image_shift: int = 0,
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
        self.n_steps = n_steps
        self.n_critics = n_critics
        self.critic_sampling = critic_sampling
        self.n_critic_iterations = n_critic_iterations
        self.critic_alpha = critic_alpha
        self.advantage_learning = advantage_learning
        self.actor_lambda = actor_lambda
        self.critic_epochs = critic_epochs
        self.actor_epochs = actor_epochs
        self.actor_update = actor_update
        self.backend = backend
        self.acting_advice = acting_advice
        self.learning_advice = learning_advice
        self.advised_episodes = advised_episodes
        self._advised_envs: np.ndarray | None = None  # which envs' current episodes are advised
        # The advisor, its info key and the advice of the current states (saved with the model)
        self.transfer = Transfer(advisor, advisor_obs_key)
        # Privileged critics: the info entry they read, of the states now acted in (saved with the model)
        self.critic_obs_key = critic_obs_key
        self.critic_inputs = InfoObservations(critic_obs_key) if critic_obs_key is not None else None
        self.critic_observation_space: spaces.Box | None = None  # found at the first setup
        self.image_shift = image_shift
        self._check_hyperparameters()

        tl = fading("learning_advice", learning_advice)
        if advisor is None and max(tl(1.0), tl(0.0)) > 0 and _init_setup_model:
            warnings.warn(
                f"learning_advice={learning_advice} has no effect without an advisor (the advice is uniform, "
                "which leaves the actor's target unchanged): pass advisor=... or set learning_advice=0",
                stacklevel=2,
            )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if self.image_shift and not holds_images(self.observation_space):
            raise ValueError(
                f"image_shift={self.image_shift} moves image observations, and {self.observation_space} holds "
                "none (a Box of shape (C, H, W)): use it with CnnPolicy or a Dict with an image entry, or set "
                "image_shift=0"
            )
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
        if self.critic_inputs is not None:
            if self.critic_observation_space is None:  # a new model: the entry's shape, from one reset
                if self.env is None:
                    raise ValueError(f"critic_obs_key={self.critic_obs_key!r} needs an env to read info from")
                self.env.reset()
                self.critic_observation_space = self.critic_inputs.space(self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
            self.policy_kwargs["critic_observation_space"] = self.critic_observation_space
        super()._setup_model()
        # n_critics is BDPI's argument: the stored policy_kwargs stay the user's (load() compares them)
        del self.policy_kwargs["n_critics"]
        if self.critic_observation_space is not None:
            del self.policy_kwargs["critic_observation_space"]
            self.replay_buffer.keep_critic_observations(self.critic_observation_space.shape)  # type: ignore[union-attr]
        if getattr(self, "mask_key", None) is None:  # a loaded model keeps its critics' masks
            # From the seed, not the global generator, so that no other seeded run changes
            self.mask_key = self.seed % 2**62 if self.seed is not None else int(np.random.default_rng().integers(2**62))
        lr = self.learning_rate if self.actor_learning_rate is None else self.actor_learning_rate
        self.actor_lr_schedule = as_schedule(lr)
        given = {key: self.__dict__.pop(key) for key in ("advisor", "advisor_obs_key") if key in self.__dict__}
        if "advisor_obs_key" in given:  # BDPI.load(path, advisor_obs_key=...)
            self.transfer.obs_key = given["advisor_obs_key"]
        if "advisor" in given:  # BDPI.load(path, advisor=...): the saved advice is dropped, the env restarts
            self.transfer.set_advisor(given["advisor"])
        else:
            self.transfer.restore()  # a loaded model's advisor spec, resolved again (or stated missing)
        self.transfer.check_actions(int(self.action_space.n))  # type: ignore[union-attr]
        if self.critic_sampling == "auto":
            # Where a trainable encoder dominates the step, encode each distinct frame once
            encoder = self.policy.critic_features_trainable or self.policy.actor_features_trainable
            self.critic_sampling = "bootstrap" if encoder else "independent"
        self.fits: PyTorchFits | None = None  # chosen by backend at the first learn()

    # ----------------------------------------------------------------------------------------
    # Transfer: the advisor (sb3_bdpi.common.transfer)
    # ----------------------------------------------------------------------------------------
    @property
    def advisor(self) -> Any:
        """The advisor as given (``None`` without, or where a loaded one could not be restored)."""
        return self.transfer.advisor

    @property
    def advisor_obs_key(self) -> str:
        return self.transfer.obs_key

    @property
    def unsaved_advisor(self) -> str | None:
        """What a loaded model's advisor was, where it could not be saved or restored."""
        return self.transfer.unsaved

    @property
    def has_advisor(self) -> bool:
        return self.transfer.active

    def set_advisor(self, advisor: Any) -> None:
        """Attach (or, with ``None``, remove) the advisor, e.g. after loading a model whose
        advisor was a Python object that could not be saved.

        :param advisor: anything ``advisor`` accepts in the constructor, or ``None``
        """
        self.transfer.set_advisor(advisor)

    def advice(self, infos: list[dict[str, Any]]) -> np.ndarray:
        """The advisor's action probabilities for the states whose infos are given: (n, n_actions);
        uniform without an advisor, which leaves policy shaping and the actor's target unchanged."""
        return self.transfer.advice(infos)

    def advised_action_probabilities(self, observation: Any, infos: list[dict[str, Any]]) -> np.ndarray:
        """pi * pi_src / (pi . pi_src) for a batch of observations and their infos (lab use;
        ``predict`` never consults the advisor)."""
        obs_tensor, _ = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            probs = self.policy.action_probabilities(obs_tensor)
            return self.transfer.shape(probs, self.transfer.advice(infos)).cpu().numpy()

    def _check_hyperparameters(self) -> None:
        """Reject hyperparameters BDPI cannot run with (at construction, and again at learn())."""
        _check_arguments(
            buffer_size=self.buffer_size,
            batch_size=self.batch_size,
            n_steps=self.n_steps,
            gamma=self.gamma,
            n_critics=self.n_critics,
            critic_sampling=self.critic_sampling,
            n_critic_iterations=self.n_critic_iterations,
            critic_alpha=self.critic_alpha,
            advantage_learning=self.advantage_learning,
            actor_lambda=self.actor_lambda,
            critic_epochs=self.critic_epochs,
            actor_epochs=self.actor_epochs,
            image_shift=self.image_shift,
            actor_update=self.actor_update,
            backend=self.backend,
            learning_advice=self.learning_advice,
            advised_episodes=self.advised_episodes,
            policy_kwargs=self.policy_kwargs,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        self.transfer.check_present()
        self._check_hyperparameters()  # again: they may have been changed since, or on load
        self._choose_fits()
        critic_inputs_fit = self.critic_inputs is None or self.critic_inputs.fits(self.n_envs)
        if not (self.transfer.fits(self.n_envs) and critic_inputs_fit):
            self._last_obs = None  # reset the env: the advice (and privileged critics) need the first states' infos
        env_reset = reset_num_timesteps or self._last_obs is None  # what super() resets the env on
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_reset:  # new first states (a new env after set_env, too): their advice
            self.transfer.start(self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
            if self.critic_inputs is not None:
                self.critic_inputs.start(self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
            self._advised_envs = None
        return result

    def _current_share(self, name: str) -> float:
        """``learning_advice`` or ``advised_episodes`` where training is now."""
        return current(name, getattr(self, name), self._current_progress_remaining)

    def _draw_advised(self, new_episodes: np.ndarray) -> np.ndarray:
        """Which envs act with advice: drawn again (``advised_episodes``) where an episode starts."""
        if self._advised_envs is None or len(self._advised_envs) != len(new_episodes):
            self._advised_envs, new_episodes = np.ones(len(new_episodes), dtype=bool), np.ones_like(new_episodes)
        share = self._current_share("advised_episodes")
        if share < 1.0:
            draws = np.random.random(len(new_episodes)) < share
            self._advised_envs = np.where(new_episodes, draws, self._advised_envs)
        else:
            self._advised_envs = self._advised_envs | new_episodes
        return self._advised_envs

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: Any,
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The advice of s_t goes with its transition; then the states now acted in are advised
        acted_in = self.transfer.step(dones, infos, self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
        replay_buffer.stage_advice(acted_in)  # type: ignore[attr-defined]
        if self.critic_inputs is not None:  # what privileged critics read of s_t and s_t+1
            critic_obs = self.critic_inputs.step(dones, infos, self.env.unwrapped.reset_infos)  # type: ignore[union-attr]
            replay_buffer.stage_critic_observations(*critic_obs)  # type: ignore[attr-defined]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._draw_advised(np.asarray(dones, dtype=bool))  # the next episodes: advised or alone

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
            if self.transfer.active and self.acting_advice:  # transfer at acting time (Eq. 3)
                if self._advised_envs is None or len(self._advised_envs) != n_envs:
                    self._draw_advised(np.ones(n_envs, dtype=bool))
                advised = th.as_tensor(self._advised_envs, device=probs.device).unsqueeze(-1)
                probs = th.where(advised, self.transfer.shape(probs), probs)  # unadvised: the learner alone
        actions = th.multinomial(probs, 1).squeeze(-1).cpu().numpy()
        return actions, actions

    # ----------------------------------------------------------------------------------------
    # Learning
    # ----------------------------------------------------------------------------------------
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        policy, critic, fits = self.policy, self.policy.critic, self._choose_fits()
        policy.set_training_mode(True)
        self._update_learning_rate(policy.critic_optimizer)
        update_learning_rate(policy.actor_optimizer, self.actor_lr_schedule(self._current_progress_remaining))

        tl = self._current_share("learning_advice")  # Eq. 5's tl, where training is now
        for _ in range(gradient_steps):
            # Every critic i gets its own minibatch b_i from the shared buffer: rows (N_c, B) of
            # the sampled batch (None: the batch holds the N_c minibatches in turn)
            batch, rows = self._sample_minibatches(batch_size)
            # image_shift: every replayed frame moved by a few pixels (DrQ), s and s' each their own
            s = policy.preprocess(shift_images(batch.observations, self.image_shift, policy.observation_space))
            # A shared extractor encodes s once for the step; only the actor's fit trains it
            features_s = policy.encode_once(s)
            # What the critics read of s and s': the observations, or the info entry (critic_obs_key;
            # then s' as the actor sees it is not needed)
            if self.critic_inputs is None:
                s_next = shift_images(batch.next_observations, self.image_shift, policy.observation_space)
                c, c_next = s, policy.preprocess(s_next)
            else:
                c, c_next = batch.critic_observations, batch.next_critic_observations
            a, r, done = (
                _per_critic(x, rows, self.n_critics) for x in (batch.actions.long(), batch.rewards, batch.dones)
            )

            # Critics (Eq. 1-2), N_t times: swap Q^A and Q^B, make Q^A's target, fit Q^A to it
            for _ in range(self.n_critic_iterations):
                critic.swap()
                with th.set_grad_enabled(fits.critic_takes_forward):  # the fit's first forward too
                    q_a = critic(policy.critic_features(c, True, rows, features_s))  # Q^A(s, .)
                with th.no_grad():
                    q_next = critic.forward_a_b(policy.critic_features(c_next, True, rows))  # Q^A(s', .), Q^B(s', .)
                    # done is 0 on time-limit truncation: those bootstrap
                    target = critic_target(
                        q_a.detach(), q_next, a, r, done, self.gamma, self.critic_alpha, self.advantage_learning
                    )
                critic_loss = fits.fit_critics(c, target, self.critic_epochs, rows, q_a)

            # Actor (Eq. 4-5): CPI towards every critic's greedy action on its own minibatch
            with th.no_grad():
                q_a = critic(policy.critic_features(c, True, rows, features_s))
                advice = _per_critic(batch.advice, rows, self.n_critics)  # pi_src of the replayed states (Eq. 5)
            groups = self.n_critics if self.actor_update == "sequential" else 1
            with th.set_grad_enabled(fits.actor_takes_forward and groups == 1):  # the joint fit's first forward too
                # pi before the update, also the logs'
                pi = policy.action_probabilities(s, preprocessed=True, features=features_s)
            actor_loss = fits.fit_actor(s, q_a, advice, self.actor_lambda, tl, self.actor_epochs, groups, rows, pi)

        self._n_updates += gradient_steps
        probs = pi.detach()  # the actor before its last update
        self.logger.record("train/n_updates", self._n_updates)
        self.logger.record("train/critic_loss", critic_loss / self.n_critics)
        self.logger.record("train/actor_loss", actor_loss)
        self.logger.record("train/entropy", -(probs * th.log(probs.clamp_min(1e-12))).sum(dim=-1).mean().item())
        self.logger.record("train/q_mean", q_a.mean().item())
        self.logger.record("train/actor_learning_rate", self.actor_lr_schedule(self._current_progress_remaining))
        if self.transfer.active:  # how often the actor's most likely action is the advisor's
            self.logger.record("train/learning_advice", tl)
            self.logger.record("train/advised_episodes", self._current_share("advised_episodes"))
            agreement = (probs.argmax(dim=-1) == batch.advice.argmax(dim=-1)).float().mean().item()
            self.logger.record("train/advice_agreement", agreement)

    def _sample_minibatches(self, batch_size: int) -> tuple[Any, th.Tensor | None]:
        """A batch of transitions, and each critic's minibatch as rows of it (``critic_sampling``)."""
        buffer = self.replay_buffer
        if self.critic_sampling == "independent":
            return buffer.sample(self.n_critics * batch_size, env=self._vec_normalize_env), None  # type: ignore[union-attr]
        if self.critic_sampling == "masks":
            batch, positions = buffer.sample_with_positions(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            masks = critic_masks(positions, self.n_critics, self.mask_key)
            return batch, masked_rows(masks, batch_size, self.device)
        batch = buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
        return batch, th.randint(batch_size, (self.n_critics, batch_size), device=self.device)

    def _choose_fits(self) -> PyTorchFits:
        """The implementation of the fits that ``backend`` names (the C++ kernels compile the first time)."""
        if self.fits is None or self.fits.policy is not self.policy:
            self.fits = make_fits(self.backend, self.policy)
        return self.fits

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
        # The transfer object is saved: the advisor's spec (or what it was) and the advice of
        # _last_obs, so that load(force_reset=False) continues the episode. The fits are rebuilt.
        return [*super()._excluded_save_params(), "actor_lr_schedule", "fits"]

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
    shift = kwargs["image_shift"]
    if isinstance(shift, bool) or not isinstance(shift, (int, np.integer)) or shift < 0:
        raise ValueError(f"image_shift must be an integer >= 0 (pixels), got {shift!r}")
    # batch_size > buffer_size is allowed: minibatches are drawn with replacement, as SB3 draws them
    if kwargs["n_steps"] != 1:
        raise ValueError(
            f"BDPI takes one-step critic targets only (n_steps=1), got n_steps={kwargs['n_steps']!r}. Its critics "
            "are off-policy (Eq. 1 learns Q* from whatever policy acted, the advisor included); an uncorrected "
            "n-step return would learn the value of the behaviour that collected the data instead"
        )
    if kwargs["actor_update"] not in ACTOR_UPDATES:
        raise ValueError(f"actor_update must be one of {ACTOR_UPDATES}, got {kwargs['actor_update']!r}")
    if kwargs["critic_sampling"] not in CRITIC_SAMPLINGS:
        raise ValueError(f"critic_sampling must be one of {CRITIC_SAMPLINGS}, got {kwargs['critic_sampling']!r}")
    if kwargs["backend"] not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {kwargs['backend']!r}")
    for name in ("critic_alpha", "actor_lambda"):
        value = kwargs[name]
        if not 0.0 < float(value) <= 1.0:
            raise ValueError(f"{name} must be in (0, 1], got {value!r}")
    if not 0.0 <= float(kwargs["advantage_learning"]) < 1.0:
        raise ValueError(f"advantage_learning must be in [0, 1), got {kwargs['advantage_learning']!r}")
    for name in ("learning_advice", "advised_episodes"):  # a share, or a fade from start to end
        fading(name, kwargs[name])
    if not 0.0 <= float(kwargs["gamma"]) <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {kwargs['gamma']!r}")
    policy_kwargs = kwargs["policy_kwargs"] or {}
    if "n_critics" in policy_kwargs and policy_kwargs["n_critics"] != kwargs["n_critics"]:
        raise ValueError(
            "Set the number of critics with BDPI(n_critics=...), not policy_kwargs['n_critics'] "
            f"(got n_critics={kwargs['n_critics']} and policy_kwargs n_critics={policy_kwargs['n_critics']})"
        )


def _per_critic(x: th.Tensor, rows: th.Tensor | None, n_critics: int) -> th.Tensor:
    """One row of ``x`` per sample of every critic's minibatch: (N_c, B, ...)."""
    return x[rows] if rows is not None else x.view(n_critics, -1, *x.shape[1:])
