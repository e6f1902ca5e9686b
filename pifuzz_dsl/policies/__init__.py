"""Policies under test: loading and batched inference.

``load_policy(source, observation_space, action_space)`` turns a stable-baselines3 zip, a
TorchScript file or a ``module:callable`` into a `Policy` with batched ``act`` (π(s)),
``sample`` (a draw from π̂(s)) and ``action_probabilities``. SB3 zips are read without
unpickling unless the caller passes ``trust_pickle=True``.
"""

from pifuzz_dsl.policies.base import (
    Policy,
    PolicyCallError,
    PolicyLoadError,
    describe_space,
    metadata_dict,
)
from pifuzz_dsl.policies.loader import POLICY_HELP, TRUST_PICKLE_HELP, load_policy
from pifuzz_dsl.policies.torchscript import save_torchscript_policy

__all__ = [
    "POLICY_HELP",
    "TRUST_PICKLE_HELP",
    "Policy",
    "PolicyCallError",
    "PolicyLoadError",
    "describe_space",
    "load_policy",
    "metadata_dict",
    "save_torchscript_policy",
]
