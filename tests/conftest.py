import warnings

import pytest

# Tiny settings that exercise every part of the update in milliseconds
TINY = dict(
    n_critics=3,
    batch_size=8,
    buffer_size=200,
    learning_starts=16,
    critic_epochs=2,
    actor_epochs=2,
    policy_kwargs=dict(net_arch=[16]),
)


@pytest.fixture(autouse=True)
def _quiet_sb3_deprecations():
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is deprecated.*", category=UserWarning)
        yield
