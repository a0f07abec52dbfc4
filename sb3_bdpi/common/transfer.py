"""Transfer by policy shaping (Plisnier et al., 2019): the advisor of a learner, in one object.

:class:`Transfer` owns everything a BDPI model needs of its source policy pi_src: the advisor
itself, the ``info`` entry that feeds it, the advice of the states being acted in, the shaping
of the learner's action probabilities (Eq. 3), and what of all that is saved with a model.
The algorithm only asks it for advice and for shaped probabilities.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch as th

from sb3_bdpi.bdpi.targets import policy_shaping
from sb3_bdpi.common.advisor import anchored, check_advice, is_spec, make_advisor
from sb3_bdpi.common.privileged import info_entries, states_now


class Transfer:
    """The advisor pi_src of a learner, fed with the privileged observation ``info[obs_key]``.

    Without an advisor the advice is uniform, which leaves policy shaping and the actor's
    target unchanged: a model without transfer is plain BDPI.

    :param advisor: anything :func:`sb3_bdpi.common.advisor.make_advisor` accepts, or ``None``
    :param obs_key: the ``info`` entry that feeds the advisor
    """

    def __init__(self, advisor: Any = None, obs_key: str = "proximity") -> None:
        self.obs_key = obs_key
        self.n_actions: int | None = None  # set by check_actions, once the env is known
        self.last_advice: np.ndarray | None = None  # pi_src of the states now acted in, (n_envs, n_actions)
        self.unsaved: str | None = None  # what a loaded model's advisor was, where it could not be restored
        self._pending_spec = False  # a spec unpickled with a saved model, resolved by restore()
        self.set_advisor(advisor)

    def set_advisor(self, advisor: Any) -> None:
        """Attach (or, with ``None``, remove) the advisor; the advice of the current states is dropped."""
        self.advise = make_advisor(advisor) if advisor is not None else None
        self.advisor = anchored(advisor)  # a path, absolute: the same file wherever the model is loaded
        self.unsaved, self._pending_spec, self.last_advice = None, False, None
        if self.n_actions is not None:
            self.check_actions(self.n_actions)

    @property
    def active(self) -> bool:
        """Whether an advisor is attached."""
        return self.advise is not None

    def check_actions(self, n_actions: int) -> None:
        advisor_actions = getattr(self.advise, "n_actions", None)
        if advisor_actions is not None and advisor_actions != n_actions:
            raise ValueError(f"the advisor has {advisor_actions} actions, the env has {n_actions}")
        self.n_actions = n_actions

    # ----------------------------------------------------------------------------------------
    # Advice
    # ----------------------------------------------------------------------------------------
    def advice(self, infos: list[dict[str, Any]]) -> np.ndarray:
        """pi_src for the states whose infos are given: (n, n_actions), rows summing to one."""
        assert self.n_actions is not None, "check_actions() first"
        if self.advise is None:
            return np.full((len(infos), self.n_actions), 1.0 / self.n_actions, dtype=np.float32)
        privileged = info_entries(infos, self.obs_key, "the advisor reads", "advisor_obs_key")
        return check_advice(self.advise(privileged), len(infos), self.n_actions)

    def start(self, reset_infos: list[dict[str, Any]]) -> None:
        """The envs were reset: advise their first states."""
        self.last_advice = self.advice(reset_infos)

    def step(self, dones: np.ndarray, infos: list[dict[str, Any]], reset_infos: list[dict[str, Any]]) -> np.ndarray:
        """The envs stepped: return the advice of the states just acted in (to store with their
        transitions) and advise the new ones (a done env was reset: its info is in ``reset_infos``)."""
        acted_in = self.last_advice
        assert acted_in is not None, "start() first"
        self.last_advice = self.advice(states_now(dones, infos, reset_infos))
        return acted_in

    def fits(self, n_envs: int) -> bool:
        """Whether the advice held is that of ``n_envs`` current states (else the envs restart)."""
        return self.last_advice is not None and len(self.last_advice) == n_envs

    # ----------------------------------------------------------------------------------------
    # Shaping (Eq. 3)
    # ----------------------------------------------------------------------------------------
    def shape(self, probs: th.Tensor, advice: np.ndarray | th.Tensor | None = None) -> th.Tensor:
        """pi * pi_src / (pi . pi_src), with the advice of the current states unless given."""
        advice = self.last_advice if advice is None else advice
        return policy_shaping(probs, th.as_tensor(advice, device=probs.device))

    # ----------------------------------------------------------------------------------------
    # Saving: a spec (string, dict, path) is saved and resolved again; a Python object is not
    # ----------------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        spec = is_spec(self.advisor)
        unsaved = self.unsaved if self.advisor is None else (None if spec else f"{type(self.advisor).__name__} object")
        return {
            "advisor": self.advisor if spec else None,
            "obs_key": self.obs_key,
            "n_actions": self.n_actions,
            "last_advice": self.last_advice,
            "unsaved": unsaved,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.advise = None
        self._pending_spec = state["advisor"] is not None

    def restore(self) -> None:
        """Resolve a saved advisor spec again; where that fails, warn and go on without it
        (a deployed policy loads without its lab-only advisor)."""
        if not self._pending_spec:
            return
        self._pending_spec = False
        try:
            self.advise = make_advisor(self.advisor)
            self.check_actions(self.n_actions)  # type: ignore[arg-type]
        except (ImportError, OSError, ValueError, TypeError) as error:
            warnings.warn(
                f"the saved advisor {self.advisor!r} could not be restored ({error}); predict() works "
                "without it, and training needs model.set_advisor(...) first",
                stacklevel=3,
            )
            self.unsaved, self.advisor, self.advise = f"{self.advisor!r} (not restored: {error})", None, None

    def check_present(self) -> None:
        """Refuse to train a model whose advisor was not saved, rather than train it without."""
        if self.unsaved is not None and self.advise is None:
            raise ValueError(
                f"this model was trained with an advisor that could not be saved ({self.unsaved}). "
                "Re-attach it with model.set_advisor(advisor), or call model.set_advisor(None) to go on "
                "training without advice."
            )
