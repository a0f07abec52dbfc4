import subprocess
import sys


def test_sb3_bdpi_never_imports_the_env_package():
    """sb3_bdpi and epuck_gym meet through Gymnasium and info only."""
    code = (
        "import sys, sb3_bdpi, sb3_bdpi.common.advisor, sb3_bdpi.common.callbacks, sb3_bdpi.zoo\n"
        "import sb3_bdpi.train, sb3_bdpi.enjoy, sb3_bdpi.record_video\n"
        "sb3_bdpi.zoo.register()\n"
        "assert 'epuck_gym' not in sys.modules, 'sb3_bdpi imported epuck_gym'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_env_package_needs_no_sb3():
    code = (
        "import sys, gymnasium as gym, epuck_gym\n"
        "gym.make('EpuckProximity-v0').close()\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('stable_baselines3', 'sb3_bdpi', 'torch')]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
