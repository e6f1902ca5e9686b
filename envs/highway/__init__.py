"""The own Highway domain (paper §8.1): exact discrete dynamics, gymnasium env, adapter.

Importing this package registers ``pifuzz/Highway-v0`` with gymnasium (idempotent). The
``schema`` module stays import-light for the compiler; heavy parts load lazily on use.
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "pifuzz/Highway-v0"


def register() -> None:
    """Register ``pifuzz/Highway-v0`` once; calling again is a no-op."""
    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="envs.highway.env:HighwayEnv")


register()
