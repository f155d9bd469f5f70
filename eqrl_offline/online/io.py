"""The folder of an online run, published by one rename at every checkpoint, and its exact resume.

    config.json, adaptor.safetensors   the adaptor as it stands (``eqrl eval --method NAME=OUT`` reads it; ``final`` is
                                       false until the run reached its env steps, and eval refuses it unless asked)
    online_state.safetensors / .json   replays, optimizer moments, RNG states, counters, the curve: what --resume needs
    checkpoints/<env steps>/           the adaptor at each checkpoint (hard-linked from the previous folder)
    curve.json                         success and Rel. NFE against env steps, the AUC (at the end)

A kill or Ctrl-C leaves the folder of the last checkpoint, whole. ``--resume`` continues from it exactly: waves start
from seeded resets, so the envs need no state; the agent, both replays, the numpy and torch RNGs, the running q_std
statistics and the counters are restored.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from safetensors.torch import load_file, save_file

from eqrl_offline.eqrl.config import config_dict
from eqrl_offline.eqrl.policy_io import CONFIG, WEIGHTS, load_agent_tensors, read_adaptor_config, save_adaptor
from eqrl_offline.eqrl.resume import (
    check_compile,
    check_numerics,
    config_diff,
    link_tree,
    load_state_tensors,
    state_tensors,
)
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import atomic_dir, check_run_out, existing, signals_deferred
from eqrl_offline.online.loop import OnlineRun, OnlineSpec, auc, train_online, validate

STATE_T, STATE_J = "online_state.safetensors", "online_state.json"


def check_inputs(sim_kind: str, task: str, sampler: Path, init: Path | None, offline_store: Path | None,
                 offline_ratio: float) -> None:
    """``eqrl train-online``'s refusals before any work: Meta-World or a LeRobot env, the sampler's own task, the
    folders it names, and --offline-ratio only with --offline-store."""
    from eqrl_offline.sampler.train import sampler_task
    from eqrl_offline.sim.tasks import parse_sim

    if sim_kind not in ("metaworld", "lerobot"):
        raise EqrlError("--sim", f"{sim_kind + ':' + task!r}: online training runs on Meta-World and LeRobot's envs")
    if sim_kind == "lerobot":
        from eqrl_offline.sim.lerobot_env import check_spec

        check_spec(task)
    for path, flag, what in ((sampler, "--sampler", "sampler folder"), (init, "--init", "adaptor folder"),
                             (offline_store, "--offline-store", "store folder")):
        if path is not None:
            existing(path, flag, what)
    trained_on = sampler_task(sampler) if sim_kind == "metaworld" else None
    if trained_on is not None and parse_sim(f"metaworld:{trained_on}")[1] != task:
        raise EqrlError("--sim", f"metaworld:{task}: the sampler {sampler} was trained on {trained_on} (its metrics.json); "
                                 "online training needs the task its sampler was trained for")
    if offline_store is None and offline_ratio != 0.5:
        raise EqrlError("--offline-ratio", "mixes offline transitions into every batch; it needs --offline-store")

def _replays(run: OnlineRun) -> dict:
    return {"replay": run.replay, **({"offline": run.offline} if run.offline is not None else {})}


def _settings(spec: OnlineSpec) -> dict:
    return {"task": spec.task, "sampler": spec.sampler_dir, "envs": spec.envs, "utd": spec.utd,
            "eval_every": spec.eval_every, "eval_episodes": spec.eval_episodes, "init": spec.init,
            "offline_store": spec.offline_store, "offline_ratio": spec.offline_ratio if spec.offline_store else 0.0,
            "offline_transitions": spec.offline_transitions, "max_steps": spec.max_steps,
            **({"sim": spec.sim} if spec.sim != "metaworld" else {}),
            **({"workers": spec.workers} if spec.workers > 1 else {}),  # absent for one process, as before it existed
            **({"device": spec.device} if spec.device != "cpu" else {})}  # absent on the CPU, likewise


def curve_doc(spec: OnlineSpec, run: OnlineRun, method: str) -> dict:
    return {"task": spec.task, "method": method or spec.cfg.preset, "start": run.meta["start"],
            "env_steps": run.env_steps, "grad_steps": run.grad_steps, "episodes": run.episodes, "seed": spec.cfg.seed,
            "settings": _settings(spec), "curve": run.curve, "final_success": run.curve[-1]["success"],
            "auc": auc(run.curve)}


def save(run: OnlineRun, spec: OnlineSpec, out: Path, replace: bool, final: bool, method: str,
         carry: bool = True) -> None:
    """Publish ``out`` whole: the adaptor, the resume state, every checkpoint so far (and at the end curve.json;
    ``carry``: the checkpoints already in ``out`` are this run's, resumed or published before; a folder --force
    replaces keeps none)."""
    with signals_deferred(), atomic_dir(out, force=replace) as tmp:
        if carry and (out / "checkpoints").is_dir():
            link_tree(out / "checkpoints", tmp / "checkpoints")
        meta = {**run.meta, "env_steps": run.env_steps, "grad_steps": run.grad_steps, "step": run.env_steps,
                "final": final, "online": True, "online_settings": _settings(spec), "method": method}
        save_adaptor(tmp, run.agent, meta)
        ck = tmp / "checkpoints" / f"{run.curve[-1]['env_steps']:09d}"
        if not ck.exists():
            ck.mkdir(parents=True)
            save_adaptor(ck, run.agent, {**meta, "final": True, "checkpoint": True})
            (ck / STATE_J).write_text(json.dumps({"running": run.agent.running.state()}))
        tensors, opt = state_tensors(run.agent, _replays(run))
        save_file(tensors, tmp / STATE_T)
        (tmp / STATE_J).write_text(json.dumps({
            "replay_pos": run.replay.pos, "offline_pos": run.offline.pos if run.offline is not None else None,
            "optimizers": opt, "numpy_rng": run.rng.bit_generator.state, "running": run.agent.running.state(),
            "curve": run.curve, "env_steps": run.env_steps, "grad_steps": run.grad_steps, "episodes": run.episodes,
            "next_eval": run.next_eval}))
        if final:
            (tmp / "curve.json").write_text(json.dumps(curve_doc(spec, run, method), indent=2) + "\n")


def restorer(spec: OnlineSpec, out: Path) -> Callable[[OnlineRun], None]:
    """Check, before any work, that ``out`` is an unfinished online run of this config and sampler; return what puts
    its state back into a fresh run."""
    cfg_d, meta = read_adaptor_config(out)
    if not meta.get("online"):
        raise EqrlError(out, "is not an online run's folder; nothing to --resume")
    if meta.get("final"):
        raise EqrlError(out, f"finished its {meta.get('env_steps')} env steps; nothing to --resume")
    if config_diff(cfg_d, config_dict(spec.cfg)) or meta.get("online_settings") != _settings(spec):
        raise EqrlError(out / CONFIG, "--resume with other settings than the run's; pass the same options")
    check_numerics(meta, out / CONFIG)
    for f in (STATE_T, STATE_J, WEIGHTS):
        if not (out / f).is_file():
            raise EqrlError(out / f, "missing; nothing to resume from")

    def restore(run: OnlineRun) -> None:
        check_compile(meta, run.agent, out / CONFIG)
        if meta.get("sampler_id") != run.meta["sampler_id"]:
            raise EqrlError(out / CONFIG, f"the run used sampler {meta.get('sampler_id')}, not {run.meta['sampler_id']}")
        try:
            tensors, state = load_file(out / STATE_T), json.loads((out / STATE_J).read_text())
            load_agent_tensors(run.agent, load_file(out / WEIGHTS), out / WEIGHTS)
        except (EqrlError, PermissionError):
            raise  # ours as they are; a state file this user may not read is the environment's fault (exit 3)
        except Exception as e:  # noqa: BLE001 - a damaged state file is bad input, named
            raise EqrlError(out, f"online state cannot be read ({type(e).__name__}: {str(e)[:120]})") from None
        load_state_tensors(run.agent, _replays(run), tensors, state["optimizers"],
                           {"replay": state["replay_pos"], "offline": state["offline_pos"]})
        run.rng.bit_generator.state = state["numpy_rng"]
        run.agent.running.load(state["running"])
        run.curve, run.env_steps, run.grad_steps = state["curve"], state["env_steps"], state["grad_steps"]
        run.episodes, run.next_eval = state["episodes"], state["next_eval"]
        run.meta["start"] = meta["start"]
    return restore


def run_to_folder(spec: OnlineSpec, out: Path, force: bool = False, on_point: Callable[[dict], None] | None = None,
                  method: str = "", resume: bool = False) -> dict:
    """Train (or ``resume``) and publish ``out`` at every checkpoint; returns the curve document."""
    out = Path(out)
    validate(spec)
    check_run_out(out, resume, force)
    restore = restorer(spec, out) if resume else None
    state = {"replace": resume}  # a first publish replaces only the folder --force allowed, or the one resumed

    def checkpoint(run: OnlineRun) -> None:
        done = run.env_steps >= spec.env_steps
        save(run, spec, out, replace=state["replace"] or force, final=done, method=method, carry=state["replace"])
        state["replace"] = True

    run = train_online(spec, on_point=on_point, on_checkpoint=checkpoint, restore=restore)
    return curve_doc(spec, run, method)
