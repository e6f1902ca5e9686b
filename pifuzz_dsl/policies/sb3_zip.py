"""Load stable-baselines3 ``.zip`` models without running code from the file.

``BaseAlgorithm.load`` unpickles parts of the zip with cloudpickle (the policy class, the
spaces, schedules), and unpickling runs code. What SB3 2.9 writes (``save_util``):

* ``data``: JSON. Values that are not JSON are a dict ``{":type:", ":serialized:"
  (base64 cloudpickle), <first-level attributes, JSON or ``str()``>}``. So the policy
  class is ``{"__module__": ..., "__init__": "<function DQNPolicy.__init__ at ...>"}``,
  the spaces carry ``_shape``, ``dtype``, ``n``, ``low``/``high`` as printed arrays, and
  ``policy_kwargs`` is plain JSON unless it holds a class (``activation_fn``), in which
  case its entries appear as ``"<class 'torch.nn.modules.activation.ReLU'>"`` strings.
* ``policy.pth``: the policy's ``state_dict`` (``torch.save``), which
  ``torch.load(weights_only=True)`` reads without executing anything.

The safe path reads only those JSON fields, maps the policy class and any class-valued
``policy_kwargs`` through allow-lists of stable-baselines3/torch classes, builds the
policy for the *environment's* spaces, and loads the weights strictly. The spaces in
``data`` are used only for comparison. ``trust_pickle=True`` uses SB3's own ``load``
instead: it supports custom policy classes, and it runs code from the file.
"""

from __future__ import annotations

import importlib
import io
import json
import re
import zipfile
import zlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from pifuzz_dsl.policies.base import (
    PolicyLoadError,
    SpaceInfo,
    check_space,
    describe_space,
    sha256_bytes,
)
from pifuzz_dsl.policies.distributions import BoxPolicy, CategoricalPolicy

MAX_DATA_BYTES = 64 * 2**20
MAX_WEIGHTS_BYTES = 2**31

# (module, class) of the SB3 policy classes the safe path rebuilds -> policy family.
_POLICY_CLASSES: dict[tuple[str, str], str] = {
    ("stable_baselines3.dqn.policies", "DQNPolicy"): "dqn",
    ("stable_baselines3.dqn.policies", "CnnPolicy"): "dqn",
    ("stable_baselines3.common.policies", "ActorCriticPolicy"): "actor_critic",
    ("stable_baselines3.common.policies", "ActorCriticCnnPolicy"): "actor_critic",
    ("stable_baselines3.sac.policies", "SACPolicy"): "sac",
    ("stable_baselines3.sac.policies", "CnnPolicy"): "sac",
    ("stable_baselines3.td3.policies", "TD3Policy"): "td3",
    ("stable_baselines3.td3.policies", "CnnPolicy"): "td3",
}

# Classes a policy_kwargs entry may name (by their printed ``<class '...'>`` form).
_KWARG_CLASSES: dict[str, tuple[str, str]] = {
    **{
        f"torch.nn.modules.activation.{n}": ("torch.nn", n)
        for n in (
            "ReLU",
            "Tanh",
            "ELU",
            "LeakyReLU",
            "GELU",
            "SiLU",
            "Sigmoid",
            "Softplus",
            "Mish",
            "SELU",
            "ReLU6",
            "Hardtanh",
            "Hardswish",
            "CELU",
        )
    },
    "torch.nn.modules.linear.Identity": ("torch.nn", "Identity"),
    **{
        f"stable_baselines3.common.torch_layers.{n}": ("stable_baselines3.common.torch_layers", n)
        for n in ("FlattenExtractor", "NatureCNN")
    },
}

# policy_kwargs entries that only matter for training.
_TRAINING_ONLY_KWARGS = {"optimizer_class", "optimizer_kwargs"}

_CLASS_REPR = re.compile(r"^<class '([\w.]+)'>$")
_INIT_REPR = re.compile(r"^<function (\w+)\.__init__ at ")


def is_sb3_zip(archive: zipfile.ZipFile) -> bool:
    names = set(archive.namelist())
    return "data" in names and ("policy.pth" in names or "_stable_baselines3_version" in names)


# -- reading the archive -------------------------------------------------------------------


def _read_member(source: str, archive: zipfile.ZipFile, name: str, limit: int) -> bytes:
    try:
        info = archive.getinfo(name)
    except KeyError:
        raise PolicyLoadError(
            f"policy {source}: not a complete stable-baselines3 model (no '{name}' in the zip)"
        ) from None
    if info.file_size > limit:
        raise PolicyLoadError(f"policy {source}: '{name}' is too large ({info.file_size} bytes)")
    try:
        return archive.read(name)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as err:
        raise PolicyLoadError(f"policy {source}: the zip is corrupted ('{name}': {err})") from None


def _read_data(source: str, archive: zipfile.ZipFile) -> dict[str, Any]:
    raw = _read_member(source, archive, "data", MAX_DATA_BYTES)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyLoadError(
            f"policy {source}: 'data' in the zip is not valid JSON ({err})"
        ) from None
    if not isinstance(data, dict):
        raise PolicyLoadError(f"policy {source}: 'data' in the zip is not a JSON object")
    return data


def _read_weights(source: str, archive: zipfile.ZipFile) -> dict[str, torch.Tensor]:
    raw = _read_member(source, archive, "policy.pth", MAX_WEIGHTS_BYTES)
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types (UnpicklingError, RuntimeError, ...)
        raise PolicyLoadError(
            f"policy {source}: 'policy.pth' cannot be read as plain weights "
            f"(torch.load weights_only=True refused it: {_weights_only_reason(err)}). If you "
            "trust this file, "
            "load it with trust_pickle (--trust-pickle), which runs code from the file."
        ) from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PolicyLoadError(f"policy {source}: 'policy.pth' is not a state_dict of tensors")
    return state


def _weights_only_reason(err: Exception) -> str:
    """The informative line of torch's long weights-only refusal (the blocked global)."""
    lines = [ln.strip() for ln in str(err).splitlines() if ln.strip()]
    for ln in lines:
        if "GLOBAL" in ln or "Unsupported" in ln:
            return ln
    return lines[0] if lines else type(err).__name__


def _algorithm(data: dict[str, Any]) -> str:
    """The SB3 algorithm, from the hyper-parameters only it saves (for the record and for
    the trusted loader, which needs the class). Checked in an order where each key is
    unique among the algorithms not yet ruled out (SAC also has target_update_interval)."""
    if "exploration_rate" in data:
        return "DQN"
    if "clip_range" in data:
        return "PPO"
    if "target_entropy" in data or "ent_coef_optimizer" in data:
        return "SAC"
    if "policy_delay" in data:
        return "TD3"
    if "gae_lambda" in data:
        return "A2C"
    return "unknown"


def _policy_class(source: str, data: dict[str, Any]) -> tuple[type, str, str]:
    """The allow-listed SB3 policy class named by ``data['policy_class']``."""
    pc = data.get("policy_class")
    if not isinstance(pc, dict):
        raise PolicyLoadError(f"policy {source}: 'data' has no readable policy_class")
    module = pc.get("__module__")
    m = _INIT_REPR.match(str(pc.get("__init__", "")))
    name = m.group(1) if m else None
    family = _POLICY_CLASSES.get((str(module), str(name)))
    if family is None:
        raise PolicyLoadError(
            f"policy {source}: policy class {module}.{name} is not one pifuzz can rebuild "
            "without unpickling (supported: the MLP/CNN policies of DQN, PPO, A2C, SAC, TD3). "
            "If you trust this file, load it with trust_pickle (--trust-pickle), which runs "
            "code from the file."
        )
    cls = getattr(importlib.import_module(str(module)), str(name))
    return cls, family, f"{module}.{name}"


def _policy_kwargs(source: str, data: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` from its JSON parts, class names mapped through the allow-list."""
    raw = data.get("policy_kwargs") or {}
    if not isinstance(raw, dict):
        raise PolicyLoadError(f"policy {source}: policy_kwargs in 'data' is not an object")
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if key.startswith(":") or key in _TRAINING_ONLY_KWARGS:
            continue
        m = _CLASS_REPR.match(value) if isinstance(value, str) else None
        if m:
            target = _KWARG_CLASSES.get(m.group(1))
            if target is None:
                raise PolicyLoadError(
                    f"policy {source}: policy_kwargs['{key}'] is {m.group(1)}, which pifuzz "
                    "does not rebuild without unpickling. If you trust this file, load it "
                    "with trust_pickle (--trust-pickle), which runs code from the file."
                )
            out[key] = getattr(importlib.import_module(target[0]), target[1])
        elif isinstance(value, str) and value.startswith(("<", "{", "[")) and ":serialized:" in raw:
            # A non-JSON value SB3 could only print (e.g. a dict holding a class).
            raise PolicyLoadError(
                f"policy {source}: policy_kwargs['{key}'] = {value[:60]!r} is stored only as "
                "a pickle; load it with trust_pickle (--trust-pickle) if you trust the file"
            )
        else:
            out[key] = value
    return out


def _parse_printed_array(text: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """Read back a numpy array SB3 stored as ``str(array)``; ``None`` if summarised."""
    if not isinstance(text, str) or "..." in text:
        return None
    try:
        values = np.array([float(t) for t in text.replace("[", " ").replace("]", " ").split()])
    except ValueError:
        return None
    if values.size != int(np.prod(shape)):
        return None
    return values.reshape(shape)


def _saved_space(entry: Any) -> SpaceInfo | None:
    """A `SpaceInfo` from the JSON side of a pickled space, or ``None`` if absent."""
    if not isinstance(entry, dict):
        return None
    kind = str(entry.get(":type:", "")).rsplit(".", 1)[-1].rstrip("'>")
    try:
        if kind == "Discrete":
            return SpaceInfo(
                kind="Discrete",
                shape=(),
                dtype=entry.get("dtype"),
                n=int(entry["n"]),
                start=int(entry.get("start", 0)),
            )
        if kind == "Box":
            shape = tuple(int(d) for d in entry["_shape"])
            return SpaceInfo(
                kind="Box",
                shape=shape,
                dtype=entry.get("dtype"),
                low=_parse_printed_array(entry.get("low"), shape),
                high=_parse_printed_array(entry.get("high"), shape),
            )
    except (KeyError, TypeError, ValueError):
        return None
    return SpaceInfo(kind=kind or "unknown", shape=tuple(entry.get("_shape") or ()), dtype=None)


# -- wrapping a built SB3 policy -------------------------------------------------------------


def _to_tensor(obs: np.ndarray) -> torch.Tensor:
    # SB3's own preprocessing (float cast, one-hot, image scaling) runs inside its modules.
    if not obs.flags.writeable:
        obs = obs.copy()
    return torch.as_tensor(obs)


def wrap_sb3_policy(
    policy: Any,
    family: str,
    *,
    observation_space: gym.Space,
    action_space: gym.Space,
    source: str,
    sha256: str,
    metadata: dict[str, Any],
    temperature: float = 1.0,
) -> CategoricalPolicy | BoxPolicy:
    """Reduce a built SB3 policy object to a head and wrap it (see `distributions`)."""
    from stable_baselines3.common.distributions import CategoricalDistribution
    from stable_baselines3.common.policies import BasePolicy

    policy.set_training_mode(False)
    common = dict(
        observation_space=observation_space,
        action_space=action_space,
        source=source,
        sha256=sha256,
        to_tensor=_to_tensor,
        metadata=metadata,
    )
    kind = f"sb3-{metadata.get('algorithm', family).lower()}"
    flat = _plain_flatten(policy, observation_space)
    if family == "dqn":
        if flat:
            mlp = policy.q_net.q_net
            return CategoricalPolicy(
                lambda t: mlp(t.float().flatten(1)), temperature=temperature, kind=kind, **common
            )
        return CategoricalPolicy(policy.q_net, temperature=temperature, kind=kind, **common)
    if family == "actor_critic":
        if getattr(policy, "use_sde", False):
            raise PolicyLoadError(
                f"policy {source}: gSDE policies (use_sde=True) are not supported"
            )

        def latent(t: torch.Tensor) -> torch.Tensor:
            if flat:
                return policy.mlp_extractor.policy_net(t.float().flatten(1))
            features = BasePolicy.extract_features(policy, t, policy.pi_features_extractor)
            return policy.mlp_extractor.forward_actor(features)

        if isinstance(action_space, gym.spaces.Discrete):
            if not isinstance(policy.action_dist, CategoricalDistribution):
                raise PolicyLoadError(f"policy {source}: expected a categorical action head")
            return CategoricalPolicy(
                lambda t: policy.action_net(latent(t)),
                temperature=temperature,
                argmax_of_softmax=True,
                kind=kind,
                **common,
            )
        return BoxPolicy(
            lambda t: (policy.action_net(latent(t)), policy.log_std),
            post="clip",
            kind=kind,
            **common,
        )
    if family == "sac":
        if getattr(policy.actor, "use_sde", False):
            raise PolicyLoadError(
                f"policy {source}: gSDE policies (use_sde=True) are not supported"
            )

        def sac_head(t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            mean, log_std, _ = policy.actor.get_action_dist_params(t)
            return mean, log_std

        return BoxPolicy(sac_head, post="tanh_rescale", kind=kind, **common)
    if family == "td3":
        return BoxPolicy(lambda t: (policy.actor(t), None), post="rescale", kind=kind, **common)
    raise PolicyLoadError(f"policy {source}: unsupported SB3 policy family {family}")


def _plain_flatten(policy: Any, observation_space: gym.Space) -> bool:
    """True when SB3's preprocessing is just ``float()`` + flatten: a non-image Box and the
    default ``FlattenExtractor``. The heads then skip SB3's generic preprocessing, which
    costs about a quarter of a batch-1 forward; the result is the same tensor."""
    from stable_baselines3.common.preprocessing import is_image_space
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if not isinstance(observation_space, gym.spaces.Box):
        return False
    if is_image_space(observation_space, check_channels=False):
        return False
    if hasattr(policy, "pi_features_extractor"):  # actor-critic
        extractor = policy.pi_features_extractor
    elif hasattr(policy, "q_net"):  # DQN
        extractor = policy.q_net.features_extractor
    else:
        return False
    return type(extractor) is FlattenExtractor


def _family_of(policy: Any) -> str:
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.dqn.policies import DQNPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    for cls, family in (
        (DQNPolicy, "dqn"),
        (ActorCriticPolicy, "actor_critic"),
        (SACPolicy, "sac"),
        (TD3Policy, "td3"),
    ):
        if isinstance(policy, cls):
            return family
    return "unknown"


# -- the two loaders ---------------------------------------------------------------------------


def _open_zip(source: str, raw: bytes) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(io.BytesIO(raw))
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as err:
        raise PolicyLoadError(
            f"policy {source}: not a readable zip file ({err}); is it truncated or corrupted?"
        ) from None


def load_sb3_zip(
    source: str,
    raw: bytes,
    observation_space: gym.Space,
    action_space: gym.Space,
    *,
    trust_pickle: bool = False,
    temperature: float = 1.0,
) -> CategoricalPolicy | BoxPolicy:
    """Load an SB3 zip held in ``raw`` (the file's bytes); see the module docstring."""
    archive = _open_zip(source, raw)
    with archive:
        data = _read_data(source, archive)
        version = ""
        if "_stable_baselines3_version" in archive.namelist():
            version = (
                _read_member(source, archive, "_stable_baselines3_version", 1024)
                .decode("utf-8", "replace")
                .strip()
            )
        algorithm = _algorithm(data)
        saved_obs = _saved_space(data.get("observation_space"))
        saved_act = _saved_space(data.get("action_space"))
        if saved_obs is not None:
            check_space(source, "observation", saved_obs, observation_space)
        if saved_act is not None:
            check_space(source, "action", saved_act, action_space)
        metadata: dict[str, Any] = {
            "format": "sb3-zip",
            "algorithm": algorithm,
            "sb3_version": version,
            "trust_pickle": trust_pickle,
        }
        if trust_pickle:
            policy, family = _load_trusted(source, raw, algorithm, observation_space, action_space)
            metadata["policy_class"] = f"{type(policy).__module__}.{type(policy).__name__}"
        else:
            cls, family, class_name = _policy_class(source, data)
            kwargs = _policy_kwargs(source, data)
            if family == "actor_critic":
                kwargs["use_sde"] = bool(data.get("use_sde", False))
            if kwargs.get("use_sde"):
                raise PolicyLoadError(
                    f"policy {source}: gSDE policies (use_sde=True) are not supported"
                )
            state = _read_weights(source, archive)
            policy = _build(source, cls, kwargs, state, observation_space, action_space)
            metadata["policy_class"] = class_name
    return wrap_sb3_policy(
        policy,
        family,
        observation_space=observation_space,
        action_space=action_space,
        source=source,
        sha256=sha256_bytes(raw),
        metadata=metadata,
        temperature=temperature,
    )


def _build(
    source: str,
    cls: type,
    kwargs: dict[str, Any],
    state: dict[str, torch.Tensor],
    observation_space: gym.Space,
    action_space: gym.Space,
) -> Any:
    """Build ``cls`` for the environment's spaces and load ``state`` strictly.

    Construction draws initial weights from torch's global generator; ``fork_rng`` puts
    that generator back, so loading a policy never changes the caller's random stream."""
    with torch.random.fork_rng(devices=[]):
        try:
            policy = cls(observation_space, action_space, lambda _progress: 0.0, **kwargs)
        except Exception as err:
            raise PolicyLoadError(
                f"policy {source}: cannot rebuild {cls.__name__} with policy_kwargs "
                f"{kwargs} for observation {describe_space(observation_space)} and action "
                f"{describe_space(action_space)}: {err}"
            ) from None
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as err:
        detail = "; ".join(line.strip() for line in str(err).splitlines()[1:4] if line.strip())
        raise PolicyLoadError(
            f"policy {source}: the saved weights do not fit a {cls.__name__} built for the "
            f"environment's spaces (observation {describe_space(observation_space)}, action "
            f"{describe_space(action_space)}): {detail or err}"
        ) from None
    return policy


def _load_trusted(
    source: str,
    raw: bytes,
    algorithm: str,
    observation_space: gym.Space,
    action_space: gym.Space,
) -> tuple[Any, str]:
    """SB3's own loader. It unpickles with cloudpickle: this runs code from the file."""
    import stable_baselines3 as sb3

    algo_cls = getattr(sb3, algorithm, None)
    if algo_cls is None:
        raise PolicyLoadError(f"policy {source}: cannot tell which SB3 algorithm saved this zip")
    try:
        model = algo_cls.load(io.BytesIO(raw), device="cpu")
    except Exception as err:
        raise PolicyLoadError(
            f"policy {source}: stable-baselines3 could not load it: {err}"
        ) from None
    from pifuzz_dsl.policies.base import space_info

    check_space(source, "observation", space_info(model.observation_space), observation_space)
    check_space(source, "action", space_info(model.action_space), action_space)
    family = _family_of(model.policy)
    if family == "unknown":
        raise PolicyLoadError(
            f"policy {source}: policy class {type(model.policy).__name__} is not a DQN, "
            "actor-critic, SAC or TD3 policy; pifuzz cannot read its action distribution"
        )
    return model.policy, family
