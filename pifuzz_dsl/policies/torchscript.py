"""Load TorchScript policies (``torch.jit.save`` files, usually ``.pt``/``.ts``).

A TorchScript archive holds TorchScript code and tensors; ``torch.jit.load`` interprets it
with torch's own runtime and does not unpickle Python objects, so no Python code from the
file runs. (It is still a program: only load models you mean to test.)

Convention (the module's ``forward`` on a float32 batch ``(B, *obs_shape)``):

* ``Discrete(n)`` actions: a tensor ``(B, n)`` of scores, logits or Q-values. π(s) is the
  arg-max, π̂(s) is ``softmax(scores / temperature)``.
* ``Box`` actions: either a tensor ``(B, *action_shape)`` of actions (deterministic:
  π̂(s) is the point mass at π(s)), or a tuple ``(mean, log_std)`` for a diagonal Gaussian
  (``log_std`` broadcastable to ``mean``). Actions and samples are clipped to the bounds.

`save_torchscript_policy` also stores the spaces the policy was made for in an extra file
``pifuzz_policy.json`` inside the archive; when present, the loader compares them with the
environment's. Without it, a probe call on a valid observation batch checks the shapes.
"""

from __future__ import annotations

import io
import json
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from pifuzz_dsl.policies.base import (
    PolicyLoadError,
    SpaceInfo,
    check_space,
    describe_space,
    probe_observations,
    sha256_bytes,
    space_info,
)
from pifuzz_dsl.policies.distributions import BoxPolicy, CategoricalPolicy

METADATA_FILE = "pifuzz_policy.json"


def is_torchscript_zip(names: list[str]) -> bool:
    """TorchScript archives are zips with ``<root>/code/`` and ``<root>/constants.pkl``."""
    return any(n.endswith("/constants.pkl") for n in names) and any("/code/" in n for n in names)


def _space_to_json(space: gym.Space) -> dict[str, Any]:
    info = space_info(space)
    out: dict[str, Any] = {"kind": info.kind, "shape": list(info.shape), "dtype": info.dtype}
    if info.kind == "Discrete":
        out.update(n=info.n, start=info.start)
    elif info.low is not None and info.high is not None:
        out.update(
            low=info.low.astype(float).ravel().tolist(),
            high=info.high.astype(float).ravel().tolist(),
        )
    return out


def _space_from_json(d: Any) -> SpaceInfo | None:
    if not isinstance(d, dict) or "kind" not in d:
        return None
    shape = tuple(int(x) for x in d.get("shape", ()))
    low = np.asarray(d["low"], dtype=float).reshape(shape) if "low" in d else None
    high = np.asarray(d["high"], dtype=float).reshape(shape) if "high" in d else None
    return SpaceInfo(
        kind=str(d["kind"]),
        shape=shape,
        dtype=d.get("dtype"),
        n=d.get("n"),
        start=int(d.get("start", 0) or 0),
        low=low,
        high=high,
    )


def save_torchscript_policy(
    module: torch.nn.Module,
    path: str,
    observation_space: gym.Space,
    action_space: gym.Space,
) -> None:
    """Script ``module`` (unless it is already scripted) and save it with its spaces."""
    meta = {
        "observation_space": _space_to_json(observation_space),
        "action_space": _space_to_json(action_space),
    }
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*torch.jit.* is deprecated")
        scripted = (
            module if isinstance(module, torch.jit.ScriptModule) else torch.jit.script(module)
        )
        torch.jit.save(
            scripted, path, _extra_files={METADATA_FILE: json.dumps(meta, sort_keys=True)}
        )


def _to_tensor(obs: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs, dtype=np.float32))


def load_torchscript(
    source: str,
    raw: bytes,
    observation_space: gym.Space,
    action_space: gym.Space,
    *,
    temperature: float = 1.0,
) -> CategoricalPolicy | BoxPolicy:
    extra = {METADATA_FILE: ""}
    try:
        with warnings.catch_warnings():
            # torch 2.9+ marks TorchScript deprecated in favour of torch.export, whose
            # loader unpickles (runs code); TorchScript stays the safe format here.
            warnings.filterwarnings("ignore", message=".*torch.jit.* is deprecated")
            module = torch.jit.load(io.BytesIO(raw), map_location="cpu", _extra_files=extra)
    except Exception as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise PolicyLoadError(
            f"policy {source}: not a loadable TorchScript file ({first})"
        ) from None
    module.eval()
    meta: dict[str, Any] = {}
    if extra[METADATA_FILE]:
        try:
            meta = json.loads(extra[METADATA_FILE])
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise PolicyLoadError(
                f"policy {source}: {METADATA_FILE} is not valid JSON ({err})"
            ) from None
        saved_obs = _space_from_json(meta.get("observation_space"))
        saved_act = _space_from_json(meta.get("action_space"))
        if saved_obs is not None:
            check_space(source, "observation", saved_obs, observation_space)
        if saved_act is not None:
            check_space(source, "action", saved_act, action_space)

    out = _probe(source, module, observation_space, action_space)
    common = dict(
        observation_space=observation_space,
        action_space=action_space,
        source=source,
        sha256=sha256_bytes(raw),
        kind="torchscript",
        to_tensor=_to_tensor,
        metadata={"format": "torchscript", "has_space_metadata": bool(meta)},
    )
    if isinstance(action_space, gym.spaces.Discrete):
        return CategoricalPolicy(module, temperature=temperature, **common)
    if isinstance(out, tuple):
        return BoxPolicy(lambda t: tuple(module(t)), post="clip", **common)
    return BoxPolicy(lambda t: (module(t), None), post="clip", **common)


def _probe(
    source: str, module: Any, observation_space: gym.Space, action_space: gym.Space
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Call the module once on a valid batch and check its output against the convention."""
    batch = 2
    obs = probe_observations(observation_space, batch)
    spaces = (
        f"the environment has observation {describe_space(observation_space)} and action "
        f"{describe_space(action_space)}"
    )
    try:
        with torch.inference_mode():
            out = module(_to_tensor(obs))
    except Exception as err:
        # TorchScript puts the interpreter's frame first and the actual error last.
        last = ([ln for ln in str(err).splitlines() if ln.strip()] or [type(err).__name__])[-1]
        raise PolicyLoadError(
            f"policy {source}: fails on an observation batch of shape {obs.shape} "
            f"({spaces}): {last.strip()}"
        ) from None
    act_shape = tuple(action_space.shape or ())
    if isinstance(action_space, gym.spaces.Discrete):
        ok = isinstance(out, torch.Tensor) and tuple(out.shape) == (batch, int(action_space.n))
        want = f"a tensor ({batch}, {int(action_space.n)}) of scores"
    else:
        flat = int(np.prod(act_shape))

        def fits(t: Any) -> bool:
            return isinstance(t, torch.Tensor) and t.numel() == batch * flat and t.shape[0] == batch

        if isinstance(out, (tuple, list)):
            ok = len(out) == 2 and fits(out[0]) and isinstance(out[1], torch.Tensor)
            if ok:
                try:
                    torch.broadcast_shapes(tuple(out[1].shape), tuple(out[0].shape))
                except RuntimeError:
                    ok = False
            out = (out[0], out[1]) if ok else out
        else:
            ok = fits(out)
        want = f"a tensor ({batch}, {', '.join(map(str, act_shape))}) of actions or (mean, log_std)"
    if not ok:
        got = (
            tuple(out.shape)
            if isinstance(out, torch.Tensor)
            else type(out).__name__ + str([tuple(getattr(t, "shape", ())) for t in out])
            if isinstance(out, (tuple, list))
            else type(out).__name__
        )
        raise PolicyLoadError(
            f"policy {source}: output {got} on a batch of {batch} does not fit: expected {want} "
            f"({spaces})"
        )
    return out
