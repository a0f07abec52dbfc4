from sb3_bdpi.bdpi.bdpi import BDPI
from sb3_bdpi.bdpi.policies import CnnPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["BDPI", "CnnPolicy", "MlpPolicy", "MultiInputPolicy"]
