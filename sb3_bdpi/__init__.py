"""sb3-bdpi: Bootstrapped Dual Policy Iteration for Stable-Baselines3, with transfer by policy shaping."""

import os
import sys

if "torch" not in sys.modules:  # OpenMP reads it once, when torch loads
    # Idle OpenMP threads sleep instead of spinning: two trainings (or a training and a test
    # suite) sharing the cores would otherwise each run ~30x slower (docs/benchmarks.md).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from sb3_bdpi.bdpi import BDPI, CnnPolicy, MlpPolicy, MultiInputPolicy  # noqa: E402

# The seed paper's three transfer settings (Section "Setup"): BDPI(..., advisor=..., **TRANSFER_SETTINGS["both"])
TRANSFER_SETTINGS = {
    "acting": dict(acting_advice=True, learning_advice=0.0),
    "learning": dict(acting_advice=False, learning_advice=0.03),
    "both": dict(acting_advice=True, learning_advice=0.01),
}

# The camera learner's deployment profile, chosen by measurement (docs/results.md); the same
# values as hyperparams/bdpi_camera_deploy.yml. With CnnPolicy's defaults (RobotCameraCNN,
# critics on bootstrap resamples of one minibatch) and the paper's 16 critics and batch 256, on
# the last CAMERA_FRAME_STACK frames (SB3's VecFrameStack, the zoo's frame_stack):
# BDPI("CnnPolicy", VecFrameStack(make_vec_env("EpuckCamera-v0"), CAMERA_FRAME_STACK), advisor=..., **CAMERA_SETTINGS)
CAMERA_SETTINGS = dict(
    learning_rate=1e-4,
    critic_obs_key="proximity",  # privileged critics: they read the proximity readings, the actor the camera
    critic_epochs=20,
    actor_epochs=1,
    acting_advice=True,
    learning_advice=0.5,
    advised_episodes=0.5,  # half the episodes unadvised: the buffer holds the student's own mistakes
)
CAMERA_FRAME_STACK = 4  # motion (its own wheel speeds) is what one frame does not show

__version__ = "0.1.0"

__all__ = [
    "BDPI",
    "CAMERA_FRAME_STACK",
    "CAMERA_SETTINGS",
    "TRANSFER_SETTINGS",
    "CnnPolicy",
    "MlpPolicy",
    "MultiInputPolicy",
    "__version__",
]
