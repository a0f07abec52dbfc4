from pathlib import Path

from stable_baselines3.common.envs import IdentityEnv
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_bdpi import BDPI
from tests.conftest import TINY

BDPI_KEYS = {"train/critic_loss", "train/actor_loss", "train/entropy", "train/q_mean", "train/n_updates"}


def test_tensorboard_event_file_has_bdpi_and_sb3_keys(tmp_path):
    model = BDPI("MlpPolicy", IdentityEnv(3, ep_length=10), tensorboard_log=str(tmp_path), seed=0, **TINY)
    model.learn(200, log_interval=1)
    event_files = list(Path(tmp_path).rglob("events.out.tfevents.*"))
    assert len(event_files) == 1 and event_files[0].parent.name == "BDPI_1"
    tags = set(EventAccumulator(str(event_files[0])).Reload().Tags()["scalars"])
    assert BDPI_KEYS <= tags
    assert {"rollout/ep_rew_mean", "time/fps"} <= tags


def test_entropy_is_the_actors():
    model = BDPI("MlpPolicy", IdentityEnv(3), seed=0, **TINY).learn(40)
    entropy = model.logger.name_to_value["train/entropy"]
    assert 0.0 < entropy <= __import__("math").log(3) + 1e-6
