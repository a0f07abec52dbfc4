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

__version__ = "0.1.0"

__all__ = ["BDPI", "TRANSFER_SETTINGS", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "__version__"]
