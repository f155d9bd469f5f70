"""``eqrl train-base``: fit the built-in flow-matching chunk policy on a store's expert chunks."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.data.store import Store
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import atomic_dir, check_out, write_json_atomic
from eqrl_offline.sampler.flow import (
    PREDICT,
    FlowConfig,
    Normalizer,
    VelocityNet,
    flow_matching_loss,
    noise_from_latent,
    sample_tau,
    save_checkpoint,
)


@dataclass
class TrainBaseConfig:
    horizon: int = 50
    latent: str = "tiled"
    steps: int = 20000
    batch: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    hidden: int = 512
    layers: int = 4
    seed: int = 0
    device: str = "cpu"
    predict: str = "velocity"  # sampler/flow.py: "data" for a chunk wider than the network (H·A > hidden)


def set_seed(seed: int) -> None:
    np.random.seed(seed)
    torch.manual_seed(seed)


def train_base(store: Store, out: Path, tc: TrainBaseConfig, force: bool = False,
               on_step: Callable[[int, float], None] | None = None) -> dict:
    """Train and write config.json, model.safetensors, normalization.safetensors and metrics.json to ``out``."""
    if tc.latent not in ("tiled", "full"):
        raise EqrlError("--latent-shape", f"{tc.latent!r} is not a latent shape; expected tiled or full")
    if tc.predict not in PREDICT:
        raise EqrlError("--predict", f"{tc.predict!r} is not a parametrization; expected {' or '.join(PREDICT)}")
    for flag, v in (("--horizon", tc.horizon), ("--steps", tc.steps), ("--batch", tc.batch), ("--hidden", tc.hidden),
                    ("--layers", tc.layers)):
        if v < 1:
            raise EqrlError(flag, f"must be >= 1, got {v}")
    if not tc.lr > 0:
        raise EqrlError("--lr", f"must be > 0, got {tc.lr}")
    check_out(Path(out), force, kind="dir")  # before two minutes of training, not after
    set_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    device = torch.device(tc.device)
    cfg = FlowConfig(obs_dim=store.state_dim, action_dim=store.action_dim, horizon=tc.horizon, latent=tc.latent,
                     hidden=tc.hidden, layers=tc.layers, predict=tc.predict,
                     features={k: store.manifest["features"][k] for k in ("observation.state", "action")},
                     store_fingerprint=store.fingerprint)
    norm = Normalizer.from_stats(store.manifest["stats"]["observation.state"], store.manifest["stats"]["action"])
    states = torch.as_tensor(store.states().copy())
    rows = np.arange(len(states))
    win = store.chunk_windows(rows, tc.horizon)
    obs_n = ((states - norm.obs_mean) / norm.obs_std).to(device)
    act_n = ((torch.as_tensor(win.actions) - norm.act_mean) / norm.act_std).to(device)
    mask = torch.as_tensor(win.mask).to(device)
    net = VelocityNet(cfg).to(device)
    # fused: its sqrt is exact (IEEE), where the default CPU path's goes through oneMKL's vector math and its bits
    # differ between CPUs (eqrl_offline/numerics.py)
    opt = torch.optim.AdamW(net.parameters(), lr=tc.lr, weight_decay=tc.weight_decay, fused=True)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=tc.steps, eta_min=tc.lr * 0.05)
    losses = []
    t0 = time.perf_counter()
    for step in range(tc.steps):
        idx = torch.as_tensor(rng.integers(0, len(rows), size=tc.batch))
        w = torch.as_tensor(rng.standard_normal((tc.batch, *cfg.latent_shape)), dtype=torch.float32, device=device)
        eps = noise_from_latent(w, cfg)
        tau = sample_tau(tc.batch, cfg, rng).to(device)
        loss = flow_matching_loss(net, obs_n[idx], act_n[idx], mask[idx], eps, tau)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if on_step is not None:
            on_step(step + 1, float(np.mean(losses[-50:])))
    metrics = {
        "steps": tc.steps,
        "final_loss": float(np.mean(losses[-200:])),
        "loss_curve": [float(np.mean(losses[i:i + 100])) for i in range(0, len(losses), 100)],
        "seconds": time.perf_counter() - t0,
        "train_config": tc.__dict__,
        "store": str(store.path),
        "store_fingerprint": store.fingerprint,
        "sim_task": recorded_task(store),
    }
    with atomic_dir(Path(out), force=force) as tmp:
        save_checkpoint(tmp, cfg, net.cpu(), norm)
        write_json_atomic(tmp / "metrics.json", metrics)
    return metrics


def recorded_task(store: Store) -> str | None:
    """The simulator task the store's dataset was recorded on (``eqrl record`` writes it to the dataset's
    ``meta/eqrl_record.json``), or None for a dataset from elsewhere."""
    import json

    path = Path(store.manifest.get("source", "")) / "meta" / "eqrl_record.json"
    try:
        task = json.loads(path.read_text()).get("task")
    except (OSError, ValueError):
        return None
    return task if isinstance(task, str) and task else None


def sampler_task(sampler: Path) -> str | None:
    """The simulator task a ``train-base`` sampler was trained for: ``sim_task`` of its ``metrics.json`` (None when
    it does not say, e.g. a LeRobot folder)."""
    import json

    try:
        task = json.loads((Path(sampler) / "metrics.json").read_text()).get("sim_task")
    except (OSError, ValueError, AttributeError):
        return None
    return task if isinstance(task, str) and task else None
