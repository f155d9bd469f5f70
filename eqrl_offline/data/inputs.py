"""What a policy takes beside its state rows: camera frames and the task string.

:class:`InputSpec` is what a sampler needs (its image features with their (C, H, W) shape, and whether it reads the
task string); :class:`Inputs` is one batch of them, row-aligned with the state rows of a sampler call. Frames are uint8
(B, 3, H, W), the layout LeRobot's decoders return; the adapter scales them to [0, 1] as ``LeRobotDataset`` does.
The store (offline), an env that replays a store, and the simulator's camera wrapper (eval) all build ``Inputs``;
every sampler call site passes them through unchanged (``sampler.interface.sample_by_k`` splits them by row).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from eqrl_offline.errors import EqrlError


@dataclass(frozen=True)
class InputSpec:
    """The inputs a policy needs beyond its state: image feature -> (C, H, W), whether it reads the task, and whether
    frames must be brought to that size first (``resize``: a diffusion policy; π0 / SmolVLA resize and pad their own)."""

    images: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    task: bool = False
    resize: bool = True

    @property
    def empty(self) -> bool:
        return not self.images and not self.task

    def dummy(self, batch: int) -> Inputs | None:
        """Grey frames and an empty task (latency calibration, warm-up); None when nothing is needed."""
        if self.empty:
            return None
        return Inputs({k: np.full((batch, *s), 128, np.uint8) for k, s in self.images.items()},
                      [""] * batch if self.task else None)


@dataclass
class Inputs:
    """One batch of camera frames (feature -> (B, 3, H, W) uint8) and task strings, row-aligned with the states."""

    images: dict[str, np.ndarray] = field(default_factory=dict)
    task: list[str] | None = None

    def __len__(self) -> int:
        if self.images:
            return len(next(iter(self.images.values())))
        return len(self.task) if self.task is not None else 0

    def take(self, idx) -> Inputs:
        idx = np.asarray(idx, dtype=np.int64)
        return Inputs({k: v[idx] for k, v in self.images.items()},
                      [self.task[i] for i in idx.tolist()] if self.task is not None else None)

    def repeat(self, n: int) -> Inputs:
        """Every row n times in a row (as ``np.repeat``): the inputs of N samples per query."""
        return self.take(np.repeat(np.arange(len(self)), n))

    @staticmethod
    def concat(parts: list[Inputs]) -> Inputs:
        if not parts:
            return Inputs()
        images = {k: np.concatenate([p.images[k] for p in parts]) for k in parts[0].images}
        task = [t for p in parts for t in p.task] if parts[0].task is not None else None
        return Inputs(images, task)


def check_against(spec: InputSpec, have: Inputs | None, batch: int) -> None:
    """A sampler call's inputs hold every image feature of the spec and the task when it reads one, ``batch`` rows."""
    if spec.empty:
        return
    if have is None:
        raise ValueError(f"the policy needs {', '.join(spec.images) or 'the task string'}; no inputs were given")
    missing = [k for k in spec.images if k not in have.images]
    if missing:
        raise ValueError(f"the policy needs image feature {missing[0]!r}; the inputs have {', '.join(have.images) or 'none'}")
    if spec.task and have.task is None:
        raise ValueError("the policy reads the task string; the inputs have none")
    if len(have) != batch:
        raise ValueError(f"inputs have {len(have)} rows for {batch} states")


def fit_frames(frames: np.ndarray, shape: tuple[int, int, int], key: str, where: str) -> np.ndarray:
    """Frames (B, 3, h, w) brought to the policy's (3, H, W): as they are when equal, resized (bilinear, antialiased)
    when only the scale differs (aspect ratios within 1/32 of each other), refused when the aspect ratio or the channel
    count does not match."""
    c, h, w = frames.shape[1:]
    if (c, h, w) == tuple(shape):
        return frames
    if c != shape[0] or abs((h / w) / (shape[1] / shape[2]) - 1) > 1 / 32:
        raise EqrlError(where, f"{key} frames are {c}x{h}x{w} (CxHxW); the policy needs {shape[0]}x{shape[1]}x{shape[2]}, "
                               "which no resize gives (another aspect ratio or channel count)")
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames)).float()
    y = F.interpolate(x, size=tuple(shape[1:]), mode="bilinear", antialias=True, align_corners=False)
    return y.round().clamp(0, 255).to(torch.uint8).numpy()
