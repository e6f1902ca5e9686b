"""The own Highway domain (paper §8.1): exact discrete dynamics, gymnasium env, adapter.

Importing this package registers two gymnasium ids (idempotent): ``pifuzz/Highway-v0``
(re-entry at cell 0 only, nearly deterministic; kept bit for bit for old campaigns) and
``pifuzz/Highway-v1`` (the paper's stochastic traffic: a car that leaves re-enters at a
random cell of its lane; ``envs.highway.dynamics``). The ``schema`` module stays
import-light for the compiler; heavy parts load lazily on use.
"""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "pifuzz/Highway-v0"
ENV_ID_V1 = "pifuzz/Highway-v1"
TRAFFIC_BY_ENV_ID = {ENV_ID: "entry", ENV_ID_V1: "stochastic"}
"""The traffic law (``envs.highway.dynamics.TRAFFIC_MODES``) of each registered id."""


def register() -> None:
    """Register both ids once; calling again is a no-op."""
    for env_id, traffic in TRAFFIC_BY_ENV_ID.items():
        if env_id not in gym.envs.registry:
            gym.register(
                id=env_id, entry_point="envs.highway.env:HighwayEnv", kwargs={"traffic": traffic}
            )


register()
