"""Fixing found bugs by training on them (issue 16 §2).

``starts`` reads the states a campaign's bug records name (each bug state and its
witness, with the record's seed); ``env`` is a gymnasium environment over any
``EnvAdapter`` whose ``reset`` starts a share of episodes from those states and the rest
from the adapter's own initial states; ``finetune`` continues training a
stable-baselines3 model on it (``pifuzz retrain``).
"""

from __future__ import annotations

from pifuzz_dsl.training.env import BugStartEnv, make_vec_env
from pifuzz_dsl.training.starts import StartsError, StartState, load_starts

__all__ = ["BugStartEnv", "StartState", "StartsError", "load_starts", "make_vec_env"]
