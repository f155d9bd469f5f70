"""Exact resume of a training run, and publishing its adaptor folder by one rename.

An adaptor folder (``--out``):
    config.json              the resolved EQRLConfig, the sampler / store it was trained for, ``step`` and ``final``
    adaptor.safetensors      actor, critic, target critic, log α, observation normalization (``policy_io.py``)
    train_state.safetensors  optimizer state (``optimizer.state_dict()`` flattened), replay arrays, torch RNG
    train_state.json         counters, numpy RNG state, running q_std stats, in-flight episodes, the rest of the
                             optimizer state
    metrics.parquet          the training log
    checkpoints/step-N/      the adaptor at step N (config.json, adaptor.safetensors, running stats)

Every save builds the whole folder in a temporary sibling (earlier checkpoints hard-linked in) and publishes it with
one rename (``fsutil.publish``): a kill at any moment leaves the previous complete folder or the new one, never a
mix of steps. ``final`` is false until the run reached ``train_steps``; eval refuses such a folder unless asked.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import polars as pl
import torch
from safetensors.torch import load_file, save_file

from eqrl_offline.checkpoint import flatten_optimizer, restore_optimizer
from eqrl_offline.eqrl.agent import as_floats
from eqrl_offline.eqrl.config import config_dict
from eqrl_offline.eqrl.offline_mdp import EpisodeStats
from eqrl_offline.eqrl.policy_io import CONFIG, WEIGHTS, load_agent_tensors, read_adaptor_config, save_adaptor
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import atomic_dir

if TYPE_CHECKING:
    from eqrl_offline.eqrl.run import Run

STATE_T = "train_state.safetensors"
STATE_J = "train_state.json"


def link_tree(src: Path, dst: Path) -> None:
    """Hard-link every file of ``src`` into ``dst`` (same tree shape); checkpoints never change once written."""
    for root, _, files in os.walk(src):
        rel = Path(root).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            try:
                os.link(Path(root) / f, dst / rel / f)
            except OSError:
                shutil.copy2(Path(root) / f, dst / rel / f)


def state_tensors(agent, replays: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """What exact resume needs as tensors: every replay's arrays (prefixed by its name), the optimizers' moments, the
    torch RNG; and the optimizers' other state (for the JSON beside them)."""
    tensors = {f"{name}.{k}": v for name, rep in replays.items() for k, v in rep.tensors().items()}
    opt_meta = {}
    for name, opt in agent.optimizers().items():
        t, opt_meta[name] = flatten_optimizer(name, opt)
        tensors |= t
    tensors["torch_rng"] = torch.get_rng_state()
    if agent.device.type == "cuda":  # the actor's sampling noise is drawn on the device
        tensors["cuda_rng"] = torch.cuda.get_rng_state(agent.device)
    return tensors, opt_meta


def load_state_tensors(agent, replays: dict, tensors: dict[str, torch.Tensor], opt_meta: dict,
                       positions: dict[str, int]) -> None:
    """Put back what :func:`state_tensors` saved (``positions``: every replay's write position)."""
    for name, opt in agent.optimizers().items():
        restore_optimizer(name, opt, tensors, opt_meta[name])
    for name, rep in replays.items():
        rep.load({k.removeprefix(f"{name}."): v for k, v in tensors.items() if k.startswith(f"{name}.")}, positions[name])
    torch.set_rng_state(tensors["torch_rng"])
    if "cuda_rng" in tensors:
        torch.cuda.set_rng_state(tensors["cuda_rng"], agent.device)


def check_device(meta: dict, agent, where: Path) -> None:
    """Refuse to resume on another device than the run's (its random draws and kernels would differ)."""
    saved, now = meta.get("device", "cpu"), "cpu" if agent.device.type == "cpu" else str(agent.device)
    if saved != now:
        raise EqrlError("--device", f"{now}: the run in {where.parent} was trained on {saved}; resume it there")


def save_run(run: Run, out: Path, checkpoint: bool) -> None:
    """Publish the adaptor and everything ``--resume`` needs (and, with ``checkpoint``, ``checkpoints/step-N``)."""
    out = Path(out)
    with atomic_dir(out, force=run.replace_out) as tmp:
        if (out / "checkpoints").is_dir():
            link_tree(out / "checkpoints", tmp / "checkpoints")
        agent, meta = run.agent, run.meta()
        save_adaptor(tmp, agent, meta)
        tensors, opt_meta = state_tensors(agent, {"replay": run.replay})
        save_file(tensors, tmp / STATE_T)
        state = {"step": run.step, "rounds": run.rounds, "replay_pos": run.replay.pos, "optimizers": opt_meta,
                 "numpy_rng": run.rng.bit_generator.state, "running": agent.running.state(), "mdp": run.mdp.state(),
                 "recent": [e.__dict__ for e in run.recent], "last_update": as_floats(run.last_update)}
        (tmp / STATE_J).write_text(json.dumps(state))
        if run.metrics:
            pl.DataFrame(run.metrics).write_parquet(tmp / "metrics.parquet")
        if checkpoint:
            ck = tmp / "checkpoints" / f"step-{run.step:07d}"
            if ck.exists():
                shutil.rmtree(ck)
            ck.mkdir(parents=True)
            save_adaptor(ck, agent, {k: v for k, v in meta.items() if k != "final"} | {"checkpoint": True})
            (ck / STATE_J).write_text(json.dumps({"running": agent.running.state(), "step": run.step}))
    run.replace_out = True  # from now on the folder is this run's own


def config_diff(saved: dict, mine: dict) -> list[str]:
    """The config keys whose values differ, ``compile_update`` aside: it says how the update runs, not what it
    computes (:func:`check_compile` compares what the run did, so a run saved before the key existed compares too)."""
    return sorted(k for k in (set(saved) | set(mine)) - {"compile_update"} if saved.get(k) != mine.get(k))


def check_compile(meta: dict, agent, where: Path) -> None:
    """A run resumes exactly only with the update it ran (``compiled_update`` in its config.json: compiled losses, or
    eager; a run saved before it was recorded ran eager)."""
    then, now = bool(meta.get("compiled_update", False)), agent.compile_requested
    if then != now:
        raise EqrlError(where, f"was trained with the {'compiled' if then else 'eager'} update, this run would "
                               f"{'compile it' if now else 'run it eager'}; resume with --set compile_update="
                               f"{'on' if then else 'off'} to continue exactly")


def check_numerics(meta: dict, where: Path) -> None:
    """A run resumes exactly only under the oneMKL branch it started under (``eqrl_offline/numerics.py``: the
    ``--numerics`` mode, or an ``MKL_CBWR`` the user set); a checkpoint from before the branch was recorded is let
    through."""
    import os

    then = (meta.get("numerics") or {}).get("mkl_cbwr")
    now = os.environ.get("MKL_CBWR", "AUTO")
    if then is not None and then != now:
        how = ("--numerics reproducible" if then.upper().startswith("COMPATIBLE") else
               "--numerics fast, with MKL_CBWR unset" if then.upper() == "AUTO" else f"MKL_CBWR={then}")
        raise EqrlError(where, f"was started under MKL_CBWR={then}, this process runs under {now}; resume with "
                               f"{how} to continue exactly")


def check_resumable(run: Run, out: Path) -> None:
    """Refuse, before any work, to resume with another config, sampler or store, or from nothing."""
    out = Path(out)
    cfg_d, meta = read_adaptor_config(out)
    diff = config_diff(cfg_d, config_dict(run.cfg))
    if diff:
        raise EqrlError(out / CONFIG, f"--resume with a different config (keys {', '.join(diff[:4])}); use the saved one")
    if meta.get("sampler_id") != run.sampler.sampler_id:
        raise EqrlError(out / CONFIG, f"checkpoint was trained with sampler {meta.get('sampler_id')}, not {run.sampler.sampler_id}")
    if meta.get("store_fingerprint") not in (None, run.store.fingerprint):
        raise EqrlError(out / CONFIG, f"checkpoint was trained on store {meta.get('store')} (fingerprint "
                                      f"{meta.get('store_fingerprint')}), not on {run.store.path} ({run.store.fingerprint})")
    check_numerics(meta, out / CONFIG)
    check_compile(meta, run.agent, out / CONFIG)
    check_device(meta, run.agent, out / CONFIG)
    for f in (STATE_T, STATE_J, WEIGHTS):
        if not (out / f).is_file():
            raise EqrlError(out / f, "missing; nothing to resume from")


def resume_run(run: Run, out: Path) -> None:
    """Restore every piece of state so the run continues exactly as if never interrupted."""
    out = Path(out)
    check_resumable(run, out)
    try:
        tensors = load_file(out / STATE_T)
        state = json.loads((out / STATE_J).read_text())
        weights = load_file(out / WEIGHTS)
    except Exception as e:  # noqa: BLE001 - a corrupt file is bad input, named
        raise EqrlError(out, f"train state cannot be read ({type(e).__name__}: {str(e)[:120]})") from None
    agent = run.agent
    load_agent_tensors(agent, weights, out / WEIGHTS)
    load_state_tensors(agent, {"replay": run.replay}, tensors, state["optimizers"], {"replay": state["replay_pos"]})
    run.rng.bit_generator.state = state["numpy_rng"]
    agent.running.load(state["running"])
    run.mdp.load(state["mdp"])
    run.step, run.rounds = state["step"], state["rounds"]
    run.recent = [EpisodeStats(**e) for e in state["recent"]]
    run.last_update = state["last_update"]
    run.replace_out = True
    mp = out / "metrics.parquet"
    run.metrics = pl.read_parquet(mp).to_dicts() if mp.is_file() else []
