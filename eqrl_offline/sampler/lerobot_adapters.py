"""Adapters from LeRobot ``PreTrainedPolicy`` objects to the frozen sampler interface F(o, w, K).

Each adapter builds the sampler's full noise (B, chunk, noise width) from w, passes it with the step budget K, and
slices the output to the real action dims. The latent is the policy's own convention unless ``latent`` says otherwise:

  * pi0 / pi05 / SmolVLA: tiled (DSRL-π0: one w ∈ R^{noise width} repeated over the chunk);
  * diffusion: full (w ∈ R^{horizon × A} is the whole initial noise, so w ~ N(0, I) is the policy's own sampling).

  * pi0 / pi05: ``predict_action_chunk(batch, noise=..., num_steps=K)``; noise width = ``max_action_dim`` (32).
  * SmolVLA:    ``predict_action_chunk(batch, noise=...)`` with K set through ``config.num_steps``.
  * Diffusion:  DDIM only, ``noise=...`` with K set through ``diffusion.num_inference_steps``. DDPM adds
                fresh noise at every step, so its output is not a function of w: it is refused.

Observation rows are the state, followed by ``observation.environment_state`` when the policy takes one. Camera frames
(the policy's ``image_features``) and the task string come as :class:`~eqrl_offline.data.inputs.Inputs` beside them
(``input_spec`` says which); frames are scaled to [0, 1] as ``LeRobotDataset`` delivers them, and everything goes
through the policy's own pre-processor (normalization; for π0 / SmolVLA the tokenizer of the task string), outputs
through its post-processor, so both are in dataset units.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from eqrl_offline.data.inputs import Inputs, InputSpec, fit_frames
from eqrl_offline.errors import EqrlError, first_line
from eqrl_offline.fsutil import file_digest
from eqrl_offline.sampler.interface import FrozenSampler, tile_latent
from eqrl_offline.sampler.policy_folder import (
    PROCESSOR_FILES,
    check_policy_folder,
    hub_offline,
    step_overrides,
    trust_remote_code,
)

KINDS = ("pi0", "pi05", "smolvla", "diffusion")
ENV_KEY = "observation.environment_state"


@contextlib.contextmanager
def recorded(obj, name: str, record: Callable):
    """``obj.name`` wrapped for the block: every call's (args, kwargs, result) also goes to ``record``; afterwards the
    class's own method again."""
    method = getattr(obj, name)

    def wrapper(*args, **kwargs):
        out = method(*args, **kwargs)
        record(args, kwargs, out)
        return out

    setattr(obj, name, wrapper)
    try:
        yield
    finally:
        delattr(obj, name)


def policy_kind(policy) -> str:
    name = getattr(policy, "name", None) or getattr(policy.config, "type", "")
    name = str(name).lower()
    if name in KINDS:
        return name
    raise EqrlError("--sampler", f"LeRobot policy type {name!r} has no adapter; supported: {', '.join(KINDS)}")


class LeRobotChunkSampler(FrozenSampler):
    """A LeRobot pi0 / pi05 / SmolVLA / DDIM-diffusion policy seen as F(o, w, K)."""

    def __init__(self, policy, state_key: str = "observation.state", latent: str | None = None,
                 extra_inputs: Callable[[torch.Tensor], dict] | None = None,
                 postprocess: Callable[[torch.Tensor], torch.Tensor] | None = None, device: str = "cpu",
                 sampler_id: str = "", preprocessor=None, postprocessor=None):
        super().__init__()
        self.kind = policy_kind(policy)
        cfg = policy.config
        if self.kind == "diffusion" and str(cfg.noise_scheduler_type).upper() != "DDIM":
            raise EqrlError("--sampler", f"diffusion policy uses {cfg.noise_scheduler_type}: DDPM adds fresh noise at "
                                         "every step, so the chunk is not deterministic given w; use a DDIM policy")
        latent = latent or ("full" if self.kind == "diffusion" else "tiled")
        if latent not in ("tiled", "full"):
            raise EqrlError("--latent", f"{latent!r}; expected tiled or full")
        self.policy = policy.to(device).eval()
        self.device = torch.device(device)
        self.state_key = state_key
        self.latent = latent
        self.extra_inputs = extra_inputs
        self.postprocess = postprocess
        self.preprocessor, self.postprocessor = preprocessor, postprocessor  # LeRobot's own pipelines (normalization)
        self.action_dim = int(cfg.output_features["action"].shape[0])
        self.state_dim = int(cfg.input_features[state_key].shape[0])
        env = cfg.input_features.get(ENV_KEY)
        self.env_dim = int(env.shape[0]) if env is not None else 0
        self.obs_dim = self.state_dim + self.env_dim  # obs rows are [state, environment_state]
        self.obs_parts = [[state_key, self.state_dim]] + ([[ENV_KEY, self.env_dim]] if self.env_dim else [])
        if self.kind == "diffusion":
            self.noise_len, self.noise_width = int(cfg.horizon), self.action_dim
            self.horizon = int(cfg.n_action_steps)
        else:
            self.noise_len, self.noise_width = int(cfg.chunk_size), int(cfg.max_action_dim)
            self.horizon = int(cfg.chunk_size)
        self.latent_shape = (self.noise_width,) if latent == "tiled" else (self.noise_len, self.noise_width)
        # π0 / SmolVLA's ``empty_cameras`` are filled by the policy itself: no frames to give for them
        images = {k: tuple(int(v) for v in f.shape) for k, f in (getattr(cfg, "image_features", None) or {}).items()
                  if "empty_camera" not in k}
        # what the policy takes beside the state: its cameras, and for a VLA with its pre-processor (whose tokenizer
        # step reads it) the task string; ``extra_inputs`` (a caller that builds them itself) replaces it
        self.input_spec = InputSpec() if extra_inputs is not None else InputSpec(
            images=images, task=self.kind != "diffusion" and preprocessor is not None, resize=self.kind == "diffusion")
        # the id names the weights, the units and the latent convention: scores or adaptors made under another
        # latent are refused by it
        self.sampler_id = f"{sampler_id or f'lerobot-{self.kind}'}+{latent}"

    @property
    def native_cell(self) -> tuple[int, int] | None:
        """The (K, C) the policy runs at under LeRobot's own ``select_action``: its denoising steps (DDIM's
        ``num_inference_steps``, else its ``num_train_timesteps``; SmolVLA's ``num_steps``) and its
        ``n_action_steps``; None when its config does not say."""
        cfg = self.policy.config
        steps = getattr(cfg, "num_steps" if self.kind == "smolvla" else "num_inference_steps", None)
        if steps is None and self.kind == "diffusion":
            steps = getattr(cfg, "num_train_timesteps", None)
        n = getattr(cfg, "n_action_steps", None)
        return (int(steps), int(n)) if steps and n else None

    def full_noise(self, w: torch.Tensor) -> torch.Tensor:
        """(B, noise width) tiled to (B, chunk, noise width), or (B, chunk, noise width) as is."""
        return tile_latent(w, self.noise_len).contiguous() if self.latent == "tiled" else w

    def _batch(self, obs: torch.Tensor, inputs: Inputs | None = None) -> dict:
        """The policy's inputs for a batch of observation rows [state, environment state] and their frames and task
        strings, through its preprocessor (LeRobot's normalization, the tokenizer) when it has one, so the policy sees
        what it saw in training. A diffusion policy's ``n_obs_steps`` are copies of the one observation, as its
        ``select_action`` fills them after a reset."""
        parts = {self.state_key: obs[:, : self.state_dim]}
        if self.env_dim:
            parts[ENV_KEY] = obs[:, self.state_dim:]
        if inputs is not None:
            for key, shape in self.input_spec.images.items():
                x = fit_frames(inputs.images[key], shape, key, "--sampler") if self.input_spec.resize else inputs.images[key]
                parts[key] = torch.from_numpy(np.ascontiguousarray(x)).to(self.device).float().div_(255.0)
            if self.input_spec.task:
                parts["task"] = list(inputs.task)
        if self.preprocessor is not None:
            keep = set(parts) - {"task"}
            parts = {k: v for k, v in self.preprocessor(parts).items() if k in keep or k.startswith("observation.language")}
        parts.pop("task", None)
        if self.kind == "diffusion":
            n = int(self.policy.config.n_obs_steps)
            batch = {k: v[:, None].expand(-1, n, *v.shape[1:]) for k, v in parts.items()}
        else:
            batch = parts
        if self.extra_inputs is not None:
            batch.update(self.extra_inputs(obs))
        return batch

    @property
    def supports_trace(self) -> bool:
        # DDIM's scheduler returns its clean-sample estimate at every step; π0 / π0.5 / SmolVLA's Euler loop calls
        # ``model.denoise_step(x_t, t)`` for the velocity, from which the estimate follows
        return self.kind == "diffusion" or hasattr(getattr(self.policy, "model", None), "denoise_step")

    def _generate_trace(self, obs: torch.Tensor, w: torch.Tensor, k: int,
                        inputs: Inputs | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk, and the clean-chunk estimate of each of the K steps through the same post-processing.

        DDIM: the scheduler's ``pred_original_sample`` at every ``step``, sliced like ``generate_actions`` slices the
        denoised sequence. π0 / π0.5 / SmolVLA (openpi's convention: x_t = t·noise + (1 − t)·actions, integrated from
        t = 1 to 0, so v = noise − actions): around the model's own ``denoise_step``,
            Â_i = x_{t_i} − t_i · v(x_{t_i}, t_i)."""
        est: list[torch.Tensor] = []
        if self.kind == "diffusion":
            cfg = self.policy.config
            start = cfg.n_obs_steps - 1
            sl = slice(start, start + cfg.n_action_steps)
            target, name = self.policy.diffusion.noise_scheduler, "step"
            record = lambda args, kwargs, out: est.append(out.pred_original_sample[:, sl])  # noqa: E731
        else:
            target, name = self.policy.model, "denoise_step"

            def record(args, kwargs, v):
                x_t, t = kwargs["x_t"], kwargs["timestep"]
                est.append(x_t - t.to(x_t.dtype).view(-1, *([1] * (x_t.dim() - 1))) * v)

        with recorded(target, name, record):
            chunk = self._generate(obs, w, k, inputs)
        return chunk, torch.stack([self._to_units(e) for e in est], dim=1)

    def _to_units(self, out: torch.Tensor) -> torch.Tensor:
        out = out[:, : self.horizon, : self.action_dim]
        if self.postprocessor is not None:  # back to dataset units (LeRobot's unnormalizer)
            out = self.postprocessor(out)
        return self.postprocess(out) if self.postprocess is not None else out

    def _generate(self, obs: torch.Tensor, w: torch.Tensor, k: int, inputs: Inputs | None = None) -> torch.Tensor:
        noise = self.full_noise(w)
        batch = self._batch(obs, inputs)
        if self.kind in ("pi0", "pi05"):
            out = self.policy.predict_action_chunk(batch, noise=noise, num_steps=k)
        elif self.kind == "smolvla":
            self.policy.config.num_steps = k
            out = self.policy.predict_action_chunk(batch, noise=noise)
        else:
            self.policy.diffusion.num_inference_steps = k
            self.policy.reset()  # empty the select_action queues: predict from this batch alone
            out = self.policy.predict_action_chunk(batch, noise=noise)
        return self._to_units(out)


def load_lerobot_sampler(path: Path, device: str = "cpu", latent: str | None = None, raw_units: bool = False) -> LeRobotChunkSampler:
    """Load a LeRobot policy saved with ``save_pretrained`` (a ``pretrained_model/`` folder of ``lerobot-train``) from a
    local folder, no hub access, with its pre- and post-processor pipelines (LeRobot's own loader): inputs and outputs
    are then in dataset units. A folder without them is refused unless ``raw_units`` says the policy takes and returns
    dataset units as they are. Before LeRobot reads any of it, the folder is checked to name no code
    (:mod:`~eqrl_offline.sampler.policy_folder`); a run that trusts remote code marks the sampler id ``+remote-code``."""
    path = Path(path)
    if not (path / "config.json").is_file():
        raise EqrlError(path, "not a sampler checkpoint: config.json is missing")
    has_processors = all((path / f).is_file() for f in PROCESSOR_FILES)
    if not has_processors and not raw_units:
        raise EqrlError(path, "has no policy_preprocessor.json / policy_postprocessor.json (LeRobot >= 0.4 keeps the "
                              "normalization there); pass --raw-units if the policy takes and returns dataset units as they are")
    check_policy_folder(path, with_processors=has_processors)
    with hub_offline():  # no download, whatever HF_HUB_OFFLINE says: a name it lacks fails to load
        try:
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.policies.factory import get_policy_class, make_pre_post_processors

            cfg = PreTrainedConfig.from_pretrained(path, local_files_only=True)
            cfg.device = device
            if not has_processors and str(cfg.type).lower() in ("pi0", "pi05", "smolvla"):
                raise EqrlError(path, f"a {cfg.type} folder needs its policy_preprocessor.json: its tokenizer step turns the "
                                      "task string into the language tokens the model reads (--raw-units cannot stand in)")
            with contextlib.redirect_stdout(io.StringIO()):  # LeRobot prints "Loading weights from local directory"
                policy = get_policy_class(cfg.type).from_pretrained(path, config=cfg, local_files_only=True)
            pre = post = None
            if has_processors:
                pre_over, post_over = (step_overrides(path, f, device) for f in PROCESSOR_FILES)
                pre, post = make_pre_post_processors(cfg, pretrained_path=str(path), preprocessor_overrides=pre_over,
                                                     postprocessor_overrides=post_over)
        except EqrlError:
            raise
        except FileNotFoundError as e:  # a file the folder names and lacks
            raise EqrlError(path, f"could not load a LeRobot policy: {first_line(e, 160)}") from None
        except OSError:
            raise  # an unreadable file (permissions, I/O): the environment's fault (exit 3), named by the CLI
        except Exception as e:  # noqa: BLE001 - LeRobot raises many types for an unusable folder
            raise EqrlError(path, f"could not load a LeRobot policy ({type(e).__name__}: {first_line(e, 160)})") from None
    digest = file_digest(path / "model.safetensors") if (path / "model.safetensors").is_file() else path.name
    units = ("" if has_processors else "+raw") + ("+remote-code" if trust_remote_code() else "")
    return LeRobotChunkSampler(policy, latent=latent, device=device, sampler_id=f"lerobot-{cfg.type}:{digest}{units}",
                               preprocessor=pre, postprocessor=post)
