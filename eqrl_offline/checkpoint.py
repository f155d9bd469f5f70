"""Checkpoint checks shared by the sampler and the adaptor: weights must match their config, by name."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from eqrl_offline.errors import EqrlError


def match_state_dict(expected: dict[str, torch.Tensor], tensors: dict[str, torch.Tensor], where: Path, config_name: str,
                     prefix: str = "", strict: bool = True) -> dict[str, torch.Tensor]:
    """The ``prefix``-ed tensors of ``tensors`` as a state dict for ``expected``; a missing, extra or reshaped
    tensor is refused with its name."""
    out = {}
    for k, v in expected.items():
        key = f"{prefix}{k}"
        if key not in tensors:
            raise EqrlError(where, f"tensor {key!r} missing; the weights do not match {config_name}")
        if tuple(tensors[key].shape) != tuple(v.shape):
            raise EqrlError(where, f"tensor {key!r} has shape {tuple(tensors[key].shape)}, {config_name} implies {tuple(v.shape)}")
        out[k] = tensors[key]
    if strict:
        extra = sorted(set(tensors) - {f"{prefix}{k}" for k in expected})
        if extra:
            raise EqrlError(where, f"unexpected tensor {extra[0]!r}; the weights do not match {config_name}")
    return out


def read_config(folder: Path, name: str, what: str, maker: str) -> dict:
    """``folder/name`` parsed as a JSON object; a missing or unparseable file is refused in one line."""
    folder = Path(folder)
    path = folder / name
    if not path.is_file():
        raise EqrlError(folder, f"not {what}: {name} is missing (make one with '{maker}')")
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise EqrlError(path, f"not valid JSON ({e})") from None
    if not isinstance(raw, dict):
        raise EqrlError(path, f"expected a JSON object, got {type(raw).__name__}")
    return raw
