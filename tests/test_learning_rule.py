"""The learning rule on tiny hand-made batches, against numbers computed by hand."""

import copy

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import IdentityEnv

from sb3_bdpi import BDPI
from sb3_bdpi.bdpi import native
from sb3_bdpi.bdpi.targets import actor_target, critic_target, greedy, policy_shaping
from tests.conftest import TINY

# One critic, two transitions, two actions
Q_A = th.tensor([[[1.0, 2.0], [3.0, 0.0]]])
Q_NEXT_A = th.tensor([[[0.5, 4.0], [2.0, 1.0]]])
Q_NEXT_B = th.tensor([[[10.0, 3.0], [1.5, 5.0]]])
ACTIONS = th.tensor([[[0], [1]]])
REWARDS = th.tensor([[[1.0], [2.0]]])


def _target(dones):
    q_next = th.stack([Q_NEXT_A, Q_NEXT_B])
    return critic_target(Q_A, q_next, ACTIONS, REWARDS, th.as_tensor(dones), gamma=0.9, alpha=0.5)


def test_critic_target_blends_taken_action_with_clipped_double_bootstrap():
    target = _target([[[0.0], [0.0]]])
    # s0: a* = argmax Q^A(s') = 1 (4.0); V = min(Q^A=4, Q^B=3) = 3; r + gV = 1 + 0.9*3 = 3.7
    #     Q(s0, 0) = 1 + 0.5 (3.7 - 1) = 2.35; action 1 not taken keeps 2.0
    # s1: a* = 0 (2.0 > 1.0); V = min(2, 1.5) = 1.5; r + gV = 2 + 1.35 = 3.35
    #     Q(s1, 1) = 0 + 0.5 (3.35 - 0) = 1.675; action 0 keeps 3.0
    np.testing.assert_allclose(target.numpy(), [[[2.35, 2.0], [3.0, 1.675]]], rtol=1e-6)


def test_terminal_transition_does_not_bootstrap():
    target = _target([[[0.0], [1.0]]])
    # s1 terminal: r + gV = 2, so Q(s1, 1) = 0 + 0.5 * 2 = 1
    np.testing.assert_allclose(target.numpy(), [[[2.35, 2.0], [3.0, 1.0]]], rtol=1e-6)


def test_advantage_learning_lowers_only_a_non_greedy_taken_action():
    q_next = th.stack([Q_NEXT_A, Q_NEXT_B])
    dones = th.zeros(1, 2, 1)
    target = critic_target(Q_A, q_next, ACTIONS, REWARDS, dones, gamma=0.9, alpha=0.5, advantage_learning=0.8)
    # s0: the taken action 0 (1.0) is 1.0 below the greedy 2.0: r + gV = 3.7 - 0.8 * 1.0 = 2.9,
    #     Q(s0, 0) = 1 + 0.5 (2.9 - 1) = 1.95 (2.35 without)
    # s1: the taken action 1 (0.0) is 3.0 below the greedy 3.0: 3.35 - 2.4 = 0.95, Q(s1, 1) = 0.475
    np.testing.assert_allclose(target.numpy(), [[[1.95, 2.0], [3.0, 0.475]]], rtol=1e-6)
    greedy_taken = th.tensor([[[1], [0]]])  # the greedy actions taken: no gap, Eq. 1's target
    np.testing.assert_allclose(
        critic_target(Q_A, q_next, greedy_taken, REWARDS, dones, 0.9, 0.5, advantage_learning=0.8).numpy(),
        critic_target(Q_A, q_next, greedy_taken, REWARDS, dones, 0.9, 0.5).numpy(),
    )


def test_greedy_is_one_hot_argmax():
    np.testing.assert_array_equal(greedy(th.tensor([[1.0, 3.0, 2.0]])).numpy(), [[0, 1, 0]])


def test_actor_cpi_target():
    pi = th.tensor([[[0.5, 0.5]]])
    q = th.tensor([[[1.0, 3.0]]])
    # (1 - 0.05) * [0.5, 0.5] + 0.05 * [0, 1]
    np.testing.assert_allclose(actor_target(pi, q, 0.05).numpy(), [[[0.475, 0.525]]], rtol=1e-6)


def test_actor_target_with_learning_time_advice():
    pi = th.tensor([[[0.5, 0.5]]])
    q = th.tensor([[[1.0, 3.0]]])
    advice = th.tensor([[[0.9, 0.1]]])
    # C = 0.05, B = 0.95 * 0.5 = 0.475, A = 0.475; shaped = [0.45, 0.05] / 0.5 = [0.9, 0.1]
    # 0.475 [0.5, 0.5] + 0.475 [0.9, 0.1] + 0.05 [0, 1] = [0.665, 0.335]
    target = actor_target(pi, q, 0.05, advice=advice, learning_advice=0.5)
    np.testing.assert_allclose(target.numpy(), [[[0.665, 0.335]]], rtol=1e-6)
    # tl = 0 is plain BDPI
    np.testing.assert_allclose(actor_target(pi, q, 0.05, advice, 0.0).numpy(), [[[0.475, 0.525]]], rtol=1e-6)


@pytest.mark.parametrize("tl, critics_win", [(0.5, False), (0.06, False), (0.04, True), (0.01, True)])
def test_one_action_advice_keeps_the_last_word_above_tl_lambda_over_one_minus_lambda(tl, critics_win):
    """docs/transfer.md, "Who has the last word": repeated targets reach (B adv + C greedy) / (B + C),
    so the advisor's action stays the argmax where the critics disagree iff tl > 0.05 / 0.95."""
    advice = th.tensor([[[0.0, 1.0, 0.0]]])
    q = th.tensor([[[1.0, 0.0, 0.0]]])  # the critics prefer action 0
    pi = th.full((1, 1, 3), 1 / 3)
    for _ in range(3000):
        pi = actor_target(pi, q, 0.05, advice, tl)
    b, c = 0.95 * tl, 0.05
    np.testing.assert_allclose(pi[0, 0, :2].numpy(), [c / (b + c), b / (b + c)], atol=1e-4)
    assert (pi[0, 0].argmax().item() == 0) == critics_win


def test_policy_shaping_and_disjoint_support():
    pi = th.tensor([[0.2, 0.8, 0.0], [0.5, 0.5, 0.0]])
    advice = th.tensor([[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])
    shaped = policy_shaping(pi, advice)
    np.testing.assert_allclose(shaped[0].numpy(), [0.2, 0.8, 0.0], rtol=1e-6)  # (0.1, 0.4) / 0.5
    # zero dot product: no information in the product, the learner's own policy is kept
    np.testing.assert_allclose(shaped[1].numpy(), [0.5, 0.5, 0.0])
    assert th.isfinite(shaped).all()


def _model(**kwargs):
    model = BDPI("MlpPolicy", IdentityEnv(2), seed=0, **{**TINY, **kwargs})
    model.learn(40)
    return model


def _slot_params(model):
    return [[p.detach().clone() for p in slot.parameters()] for slot in model.policy.critic.slots]


def _train_once(model):
    """One training step: the critics' N_t iterations, then the actor."""
    model.train(gradient_steps=1, batch_size=model.batch_size)


def _fit_actor(model, obs, q, advice):
    """The actor's CPI update (Eq. 4-5) alone, with the model's settings."""
    groups = model.n_critics if model.actor_update == "sequential" else 1
    obs = model.policy.preprocess(obs)
    return model.fits.fit_actor(obs, q, advice, model.actor_lambda, model.learning_advice, model.actor_epochs, groups)


def test_swap_exchanges_roles_of_every_critic():
    critic = _model().policy.critic
    features = th.randn(critic.n_critics, 5, 2)
    before_a, before_b = critic(features).detach(), critic.forward_a_b(features)[1].detach()
    critic.swap()
    th.testing.assert_close(critic(features), before_b)
    th.testing.assert_close(critic.forward_a_b(features)[1], before_a)


@pytest.mark.parametrize("n_iterations", [1, 2, 3])
def test_each_iteration_swaps_then_trains_only_q_a(n_iterations):
    model = _model(n_critic_iterations=n_iterations)
    start_slot = int(model.policy.critic.a_slot)
    before = _slot_params(model)
    _train_once(model)
    after = _slot_params(model)
    trained = {(start_slot + 1 + i) % 2 for i in range(n_iterations)}
    for slot in range(2):
        changed = any(not th.equal(b, a) for b, a in zip(before[slot], after[slot]))
        assert changed == (slot in trained), f"slot {slot}"
    assert int(model.policy.critic.a_slot) == (start_slot + n_iterations) % 2


def test_every_iteration_bootstraps_from_the_current_q_a_and_q_b(monkeypatch):
    """Each iteration's target reads Q^A(s') and Q^B(s') as they are after its swap: Q^A of an
    iteration after the first is the last iteration's Q^B (not fitted since), its Q^B the Q^A just fitted."""
    import sb3_bdpi.bdpi.bdpi as bdpi_module

    model = _model(n_critic_iterations=3)
    seen = []

    def checked_target(q_a_s, q_next, *args):
        seen.append(q_next.clone())
        return critic_target(q_a_s, q_next, *args)

    monkeypatch.setattr(bdpi_module, "critic_target", checked_target)
    _train_once(model)
    assert len(seen) == 3
    assert th.equal(seen[1][0], seen[0][1]) and not th.equal(seen[1][1], seen[0][0]), "Q^B of iteration 1 was fitted"
    assert th.equal(seen[2][0], seen[1][1]) and not th.equal(seen[2][1], seen[1][0])


def test_critics_are_independent():
    """Every critic has its own minibatch and its own gradient: its update matches training it alone."""
    model = _model(n_critics=2, critic_epochs=3)
    critic = model.policy.critic
    features = th.randn(2, 8, 2)
    target = th.randn(2, 8, 2)
    saved = {k: v.clone() for k, v in critic.state_dict().items()}
    opt_state = copy.deepcopy(model.policy.critic_optimizer.state_dict())

    def fit(target):
        for _ in range(3):
            loss = ((critic(features) - target) ** 2).mean(dim=(1, 2)).sum()
            model.policy.critic_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            model.policy.critic_optimizer.step()
        return critic(features).detach()

    both = fit(target)
    critic.load_state_dict(saved)
    model.policy.critic_optimizer.load_state_dict(opt_state)
    other = target.clone()
    other[1] += 100.0  # a very different target for critic 1 only
    changed = fit(other)
    th.testing.assert_close(changed[0], both[0])  # critic 0 does not see critic 1's target
    assert not th.allclose(changed[1], both[1])


def test_critic_fit_moves_q_a_towards_target():
    # continuous, all-distinct states, so that every target can be fitted
    model = BDPI("MlpPolicy", "CartPole-v1", seed=0, **{**TINY, "critic_epochs": 300, "learning_rate": 1e-2})
    model.learn(60)
    data = model.replay_buffer.sample(model.n_critics * model.batch_size)
    shape = (model.n_critics, model.batch_size, 1)
    args = (data.actions.long().view(shape), data.rewards.view(shape), data.dones.view(shape))
    critic = model.policy.critic
    with th.no_grad():
        f, nf = model.policy.critic_features(data.observations), model.policy.critic_features(data.next_observations)
        target = critic_target(critic(f), critic.forward_a_b(nf), *args, model.gamma, model.critic_alpha)
        error_before = ((critic(f) - target) ** 2).mean()
    model.fits.fit_critics(model.policy.preprocess(data.observations), target, model.critic_epochs)
    with th.no_grad():
        error_after = ((critic(f) - target) ** 2).mean()
    # 300 Adam steps at 1e-2 reach a floor near 5% of the starting error (0.0502 on one 2-core host,
    # below 0.05 on another): a tenfold decrease is the promise, the floor's exact place is the host's
    assert error_after < 0.1 * error_before


@pytest.mark.parametrize("actor_update", ["sequential", "joint"])
def test_actor_fit_reaches_cpi_target(actor_update):
    model = _model(actor_epochs=300, actor_learning_rate=1e-2, actor_update=actor_update)
    obs = th.tensor([0, 1]).repeat(model.n_critics * 4)  # both states, in every critic's batch
    q = th.tensor([[0.0, 1.0], [1.0, 0.0]]).repeat(model.n_critics * 4, 1).view(model.n_critics, 8, 2)
    with th.no_grad():
        pi = model.policy.action_probabilities(obs).view(q.shape)
    _fit_actor(model, obs, q, th.full_like(q, 0.5))
    with th.no_grad():
        new_pi = model.policy.action_probabilities(obs).view(q.shape)
    greedy = th.tensor([[0.0, 1.0], [1.0, 0.0]]).repeat(model.n_critics * 4, 1).view(q.shape)
    lam = model.actor_lambda
    if actor_update == "joint":  # one CPI step: (1 - lambda) pi + lambda greedy
        expected = (1 - lam) * pi + lam * greedy
    else:  # N_c CPI steps in a row, every critic with the same greedy policy
        expected = greedy + (1 - lam) ** model.n_critics * (pi - greedy)
    th.testing.assert_close(new_pi, expected, atol=2e-3, rtol=0)


def test_sequential_actor_update_uses_the_actor_after_each_fit(monkeypatch):
    """Critic i's target is computed from the actor as critic i-1's fit left it: recorded on the
    PyTorch reference; the C++ update (which makes them inside) must produce the same targets."""
    from sb3_bdpi.bdpi import fits

    model = _model(actor_update="sequential", backend="pytorch")
    fused_model = copy.deepcopy(model)
    obs = th.tensor([0, 1]).repeat(model.n_critics * 4)
    q = th.rand(model.n_critics, 8, 2, generator=th.Generator().manual_seed(0))
    seen = []

    def recording_target(pi, q_a, *args):
        seen.append((pi.clone(), actor_target(pi, q_a, *args)))
        return seen[-1][1]

    monkeypatch.setattr(fits, "actor_target", recording_target)
    _fit_actor(model, obs, q, th.full_like(q, 0.5))
    monkeypatch.undo()
    assert len(seen) == model.n_critics
    for i, (pi_before, target) in enumerate(seen):
        expected = actor_target(pi_before.view(1, 8, 2), q[i : i + 1], model.actor_lambda)
        th.testing.assert_close(target, expected.view(8, 2))
    assert not th.allclose(seen[0][0], seen[-1][0])  # the actor moved between the critics

    if native.library() is None:
        pytest.skip("no C++ compiler: there is no fused update to compare")
    fused_model.fits = fits.make_fits("native", fused_model.policy)
    fused_targets, fit_cpi = [], native.fit_cpi
    monkeypatch.setattr(native, "fit_cpi", lambda *args: fused_targets.append(fit_cpi(*args)) or fused_targets[-1])
    _fit_actor(fused_model, obs, q, th.full_like(q, 0.5))
    assert fused_targets[0] is not None, "the fused update did not run"
    recorded = th.stack([target.view(8, 2) for _, target in seen])
    th.testing.assert_close(fused_targets[0][1], recorded, atol=1e-5, rtol=1e-4)


def test_time_limit_truncation_bootstraps_termination_does_not():
    import gymnasium as gym

    class Walk(gym.Env):
        """Terminates when action 1 is taken at state 2, else truncated by TimeLimit."""

        observation_space = gym.spaces.Discrete(3)
        action_space = gym.spaces.Discrete(2)

        def reset(self, seed=None, options=None):
            super().reset(seed=seed)
            self.s = 0
            return self.s, {}

        def step(self, action):
            terminated = self.s == 2 and action == 1
            self.s = min(self.s + 1, 2)
            return self.s, 0.0, bool(terminated), False, {}

    env = gym.wrappers.TimeLimit(Walk(), max_episode_steps=4)
    model = BDPI("MlpPolicy", env, seed=0, **TINY).learn(150)
    buffer = model.replay_buffer
    n = buffer.pos if not buffer.full else buffer.buffer_size
    dones, timeouts = buffer.dones[:n, 0], buffer.timeouts[:n, 0]
    assert timeouts.sum() > 0 and (dones * (1 - timeouts)).sum() > 0
    sample = buffer._get_samples(np.arange(n))
    # what the critic target sees: 1 only for real terminations
    np.testing.assert_array_equal(sample.dones.numpy()[:, 0], dones * (1 - timeouts))
    # through the target, with the hand numbers of the tests above (s1 of the tiny batch):
    truncated = sample.dones[int(np.flatnonzero(timeouts)[0])]
    terminated = sample.dones[int(np.flatnonzero(dones * (1 - timeouts))[0])]
    for done, q_s1 in ((truncated, 1.675), (terminated, 1.0)):  # bootstraps / does not
        target = _target(th.stack([th.zeros(1), done]).view(1, 2, 1))
        np.testing.assert_allclose(target.numpy(), [[[2.35, 2.0], [3.0, q_s1]]], rtol=1e-6)
