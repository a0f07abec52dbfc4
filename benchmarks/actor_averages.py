"""Polyak averages of a BDPI run's actor weights, saved as deployable models beside the run's own.

The greedy policy of a single final iterate moves with the last few thousand actor updates: the
zoo's evaluations of one run swing by 100 and more between checkpoints 2,500 steps apart, and so
do the starts from which it ends at a wall. An exponential moving average of the weights (as
deployed imitation policies often use) is a candidate for a steadier deployed policy. This
callback tracks one average per ``tau`` while the run trains, without touching the training
itself (no RNG draw, the actor that acts and learns is the run's own), so each average is
compared paired with the final actor of the same run:

    python -m sb3_bdpi.train --algo bdpi --env EpuckCamera-v0 --conf-file bdpi_camera_deploy ... \\
      -params "callback:{'benchmarks.actor_averages.ActorAverages': dict(taus=[0.001, 0.003], folder='F')}"

writes ``F/actor_average_0.001.zip`` (the run's model with the averaged actor) and so on, to deploy
with ``benchmarks/deployed_actions.py`` beside the run's final ``EpuckCamera-v0.zip``.
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import polyak_update


class ActorAverages(BaseCallback):
    """After every actor update, avg <- (1 - tau) avg + tau actor, for each ``tau``; saved at the end."""

    def __init__(self, taus: list[float], folder: str, verbose: int = 0) -> None:
        super().__init__(verbose)
        if not taus or any(not 0.0 < float(t) <= 1.0 for t in taus):
            raise ValueError(f"taus must be a non-empty list of numbers in (0, 1], got {taus!r}")
        self.taus = [float(t) for t in taus]
        self.folder = Path(folder)
        self.averages: list[dict[str, th.Tensor]] = []
        self._seen_updates = 0

    def _on_training_start(self) -> None:
        state = self.model.policy.actor.state_dict()
        self.averages = [copy.deepcopy(state) for _ in self.taus]
        self._seen_updates = self.model._n_updates

    def _on_step(self) -> bool:
        self._update()
        return True

    def _update(self) -> None:
        new_updates = self.model._n_updates - self._seen_updates
        if new_updates == 0:  # no actor update since the last step
            return
        self._seen_updates = self.model._n_updates
        state = self.model.policy.actor.state_dict()
        weights = [name for name, value in state.items() if value.is_floating_point()]
        for tau, average in zip(self.taus, self.averages):
            # k updates seen at once (gradient_steps > 1) count as k Polyak steps
            polyak_update([state[n] for n in weights], [average[n] for n in weights], 1.0 - (1.0 - tau) ** new_updates)
            for name in state.keys() - set(weights):  # counters such as a batch norm's: the actor's own
                average[name].copy_(state[name])

    def _on_training_end(self) -> None:
        self._update()  # the update after the last step
        actor = self.model.policy.actor
        own = copy.deepcopy(actor.state_dict())
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            for tau, average in zip(self.taus, self.averages):
                actor.load_state_dict(average)
                self.model.save(self.folder / f"actor_average_{tau:g}.zip")
        finally:
            actor.load_state_dict(own)
