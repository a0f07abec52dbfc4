"""The regression targets of BDPI, written as the equations of the papers.

Shapes: ``N`` critics, ``B`` transitions per critic, ``|A|`` actions.
Equation numbers refer to Plisnier et al. (2019), "Transfer Learning Across Simulated
Robots With Different Sensors".
"""

from __future__ import annotations

import torch as th


def critic_target(
    q_a: th.Tensor,
    q_next: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    dones: th.Tensor,
    gamma: float,
    alpha: float,
    advantage_learning: float = 0.0,
) -> th.Tensor:
    """Aggressive Bootstrapped Clipped DQN target for Q^A (Eq. 1 and 2).

    V(s') = min_{l in {A, B}} Q^l(s', argmax_a' Q^A(s', a'))
    Q^A(s, a) <- Q^A(s, a) + alpha (r + gamma V(s') - Q^A(s, a))   for the taken action a only;
    the other actions keep the current prediction as target, so they are not moved.

    With ``advantage_learning`` = beta > 0 (Bellemare et al., 2016, beyond the paper), the
    bootstrap r + gamma V(s') is lowered by beta (max_b Q^A(s, b) - Q^A(s, a)): a taken action
    that is not the greedy one is pushed further below it, which widens the gaps between actions
    (gaps smaller than the critics' error make argmax a coin) and keeps the greedy action.

    :param q_a: Q^A(s, .), shape (N, B, |A|)
    :param q_next: Q^A(s', .) and Q^B(s', .) stacked, shape (2, N, B, |A|)
    :param actions: taken actions, shape (N, B, 1), int64
    :param rewards: shape (N, B, 1)
    :param dones: 1 where s' is terminal (no bootstrap), 0 otherwise (time-limit truncation
        included), shape (N, B, 1)
    :param gamma: discount factor
    :param alpha: the critic's learning rate alpha in Eq. 1 (not an optimizer learning rate)
    :param advantage_learning: beta of advantage learning, in [0, 1) (0: Eq. 1 as the paper)
    :return: target for Q^A(s, .), shape (N, B, |A|)
    """
    greedy_next = q_next[0].argmax(dim=-1, keepdim=True)  # argmax_a' Q^A(s', a')
    v_next = q_next.gather(-1, greedy_next.expand(2, *greedy_next.shape)).min(dim=0).values
    q_sa = q_a.gather(-1, actions)
    td_target = rewards + (1.0 - dones) * gamma * v_next
    if advantage_learning:
        td_target = td_target - advantage_learning * (q_a.max(dim=-1, keepdim=True).values - q_sa)
    return q_a.scatter(-1, actions, q_sa + alpha * (td_target - q_sa))


def greedy(q: th.Tensor) -> th.Tensor:
    """Gamma(Q): the one-hot greedy policy of Q over the last dimension."""
    return th.nn.functional.one_hot(q.argmax(dim=-1), q.shape[-1]).to(q.dtype)


def policy_shaping(pi: th.Tensor, advice: th.Tensor) -> th.Tensor:
    """Griffith et al.'s policy shaping (Eq. 3): pi * pi_src / (pi . pi_src).

    Where pi and pi_src share no support (zero dot product), the product carries no
    information: the learner's own pi is returned for those rows, so actions are never NaN.
    """
    product = pi * advice
    dot = product.sum(dim=-1, keepdim=True)
    return th.where(dot > 0, product / dot.clamp_min(th.finfo(pi.dtype).tiny), pi)


def cpi_weights(actor_lambda: float, learning_advice: float) -> tuple[float, float, float]:
    """(A, B, C) of Eq. 5: C = lambda, B = (1 - C) tl, A = 1 - B - C (tl = 0: Eq. 4)."""
    c = actor_lambda
    b = (1.0 - c) * learning_advice
    return 1.0 - b - c, b, c


def actor_target(
    pi: th.Tensor,
    q_a: th.Tensor,
    actor_lambda: float,
    advice: th.Tensor | None = None,
    learning_advice: float = 0.0,
) -> th.Tensor:
    """Conservative Policy Iteration target of the actor (Eq. 4, and Eq. 5 with advice).

    Without advice:  pi(s) <- (1 - lambda) pi(s) + lambda Gamma(Q^A_i(s, .))
    With advice:     pi(s) <- A pi(s) + B (pi(s) * pi_src(s) / pi(s) . pi_src(s)) + C Gamma(Q^A_i(s, .))
                     with C = lambda, B = (1 - C) tl, A = 1 - B - C.

    :param pi: actor probabilities on the replayed states, shape (N, B, |A|)
    :param q_a: Q^A_i(s, .) after the critic update, shape (N, B, |A|)
    :param actor_lambda: lambda (C), the actor's CPI step (not an optimizer learning rate)
    :param advice: pi_src on the same states, shape (N, B, |A|), or None
    :param learning_advice: tl, the weight of the advice in the target
    :return: the actor's regression target, shape (N, B, |A|)
    """
    a, b, c = cpi_weights(actor_lambda, learning_advice if advice is not None else 0.0)
    target = a * pi + c * greedy(q_a)
    if b > 0.0:
        target = target + b * policy_shaping(pi, advice)  # type: ignore[arg-type]
    return target
