"""`load_policy`: one entry point for every policy form the CLI accepts.

The form is decided from the source itself, never from a spec:

* an existing file that is a stable-baselines3 zip (a ``data`` JSON and ``policy.pth``)
  → `sb3_zip` (weights-only unless ``trust_pickle``);
* an existing file that is a TorchScript archive → `torchscript`;
* ``pkg.module:attr`` or ``file.py:attr`` → `callables` (imports, so runs, that code,
  and only as the trust rule allows: `pifuzz_dsl.trust`, docs/security.md).

Anything else is a `PolicyLoadError` whose message says what was expected.
"""

from __future__ import annotations

import io
import os
import zipfile

import gymnasium as gym

from pifuzz_dsl.policies.base import (
    Policy,
    PolicyLoadError,
    read_policy_file,
    require_supported,
    sha256_bytes,
)
from pifuzz_dsl.policies.callables import is_callable_source, load_callable
from pifuzz_dsl.policies.sb3_zip import is_sb3_zip, load_sb3_zip
from pifuzz_dsl.policies.torchscript import is_torchscript_zip, load_torchscript
from pifuzz_dsl.trust import Trust

TRUST_PICKLE_HELP = (
    "Load a stable-baselines3 zip with SB3's own loader, which unpickles it: this RUNS CODE "
    "stored in the file. Only for files you trust. Without it, pifuzz reads SB3 zips as "
    "JSON plus weights-only tensors and never unpickles."
)
"""Help text for the CLI's ``--trust-pickle`` option (issue 7: --help must say it)."""

POLICY_HELP = (
    "The policy under test: a stable-baselines3 .zip (DQN, PPO, A2C, SAC, TD3; read "
    "without unpickling), a TorchScript file (.pt/.ts), or pkg.module:callable / "
    "file.py:callable (imports that Python module, which runs its code; a policy named "
    "here is trusted because you name it, see docs/security.md)."
)


def load_policy(
    source: str,
    env_observation_space: gym.Space,
    env_action_space: gym.Space,
    *,
    trust_pickle: bool = False,
    temperature: float = 1.0,
    gate: Trust | None = None,
    expected_sha256: str | None = None,
) -> Policy:
    """Load ``source`` as a batched `Policy` for the environment's spaces.

    ``temperature`` applies to ``Discrete`` policies: π̂(s) = softmax(scores / T), where the
    scores are Q-values (DQN, a TorchScript Q-net) or logits (PPO, A2C). The default 1 is
    the trained distribution for logits and the plain Boltzmann policy for Q-values.

    ``gate`` says who named ``source`` (default: the user, on the command line), which
    decides whether Python code may be imported (`pifuzz_dsl.trust`). ``expected_sha256``
    (a campaign's record) must equal the hash of the file's bytes, compared before any of
    them is parsed, unpickled or run.

    Raises `PolicyLoadError` (a complete user-facing message) for a missing, unreadable,
    corrupted or unsupported file and for a policy whose spaces do not fit the env."""
    if not temperature > 0:
        raise PolicyLoadError(f"policy {source}: temperature must be > 0, got {temperature}")
    require_supported(source, env_observation_space, env_action_space)
    if not os.path.exists(source) and is_callable_source(source):
        return load_callable(source, env_observation_space, env_action_space, gate=gate,
                             expected_sha256=expected_sha256)
    if os.path.exists(source) and not os.path.isdir(source) and not os.path.isfile(source):
        # A FIFO would block the read for ever and /dev/zero never end it.
        raise PolicyLoadError(f"policy {source}: not a regular file (a FIFO or a device?)")
    raw = read_policy_file(source)
    if expected_sha256 is not None and sha256_bytes(raw) != expected_sha256:
        raise PolicyLoadError(
            f"policy {source}: sha256 {sha256_bytes(raw)[:12]}… differs from the recorded "
            f"{expected_sha256[:12]}…: not the policy the campaign ran; it is not loaded"
        )
    names: list[str] = []
    if zipfile.is_zipfile(io.BytesIO(raw)):
        try:
            with zipfile.ZipFile(io.BytesIO(raw)) as archive:
                if is_sb3_zip(archive):
                    return load_sb3_zip(
                        source,
                        raw,
                        env_observation_space,
                        env_action_space,
                        trust_pickle=trust_pickle,
                        temperature=temperature,
                    )
                names = archive.namelist()
        except zipfile.BadZipFile as err:
            raise PolicyLoadError(
                f"policy {source}: not a readable zip file ({err}); is it truncated or corrupted?"
            ) from None
        if is_torchscript_zip(names):
            return load_torchscript(
                source, raw, env_observation_space, env_action_space, temperature=temperature
            )
        if any(n.endswith("/data.pkl") for n in names) and not source.endswith(".zip"):
            raise PolicyLoadError(
                f"policy {source}: a torch.save file (pickled module or state_dict), not "
                "TorchScript; export it with torch.jit.script/trace and torch.jit.save"
            )
    if source.endswith(".zip"):
        raise PolicyLoadError(
            f"policy {source}: not a complete stable-baselines3 model zip (a 'data' JSON "
            "and 'policy.pth' were expected); is it truncated or corrupted?"
        )
    raise PolicyLoadError(
        f"policy {source}: unknown policy format; expected a stable-baselines3 .zip, a "
        "TorchScript file, or pkg.module:callable"
    )
