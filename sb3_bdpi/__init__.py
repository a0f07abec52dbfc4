"""sb3-bdpi: Bootstrapped Dual Policy Iteration for Stable-Baselines3, with transfer by policy shaping."""

from sb3_bdpi.bdpi import BDPI, CnnPolicy, MlpPolicy, MultiInputPolicy

__version__ = "0.1.0"

__all__ = ["BDPI", "CnnPolicy", "MlpPolicy", "MultiInputPolicy", "__version__"]
