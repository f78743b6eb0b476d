"""Shared settings of the test suite: tiny networks for fast SRL models, and the ``slow`` marker's meaning."""

import os

import pytest

#: The smallest SRL networks, for tests of behaviour that does not depend on learning
TINY = dict(policy_kwargs=dict(net_arch=[8], gru_hidden_size=8), dynamics_net_arch=(8,))
#: Small separate actor and critic networks, for tests that train a little or compare numbers
SMALL = dict(policy_kwargs=dict(net_arch=dict(pi=[16], qf=[16]), gru_hidden_size=16), dynamics_net_arch=(16,))
#: The time limit of a test's subprocess: a limit for a hang, not for speed (CI machines are shared and loaded)
HANG_TIMEOUT = 1800


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "slow: learns for real, or runs a CLI, the RL Zoo or the benchmark harness in a subprocess (-m 'not slow' skips)",
    )


def pytest_sessionstart(session: pytest.Session) -> None:
    # Under pytest-xdist the workers already share the cores: one torch thread each, as small networks train fastest
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import torch as th

        th.set_num_threads(1)
