"""The options every verb shares, as ``Annotated`` types, and the one validation layer.

One name means one thing across verbs:
    --episodes N      a count of episodes (record, eval); ingest selects with --episode-ids
    --seeds LIST      seed indices (eval); score's latent draws per state are --draws
    --workers N       parallel workers of this machine (eval processes); Ray actors of score are --actors
    --report-dir DIR  where a verb's reports go: reports/ by default for the verbs whose output is a report (report *,
                      sensitivity); eval and score write reports only when it is given
    --out PATH        the artifact a verb writes; an existing one is replaced only with --force
Integer sets (``--k``, ``--c``, ``--grid-k``, ``--grid-c``, ``--seeds``, ``--episode-ids``, ``--discrete``) share
one inclusive grammar (``eqrl_offline/ranges.py``). Numbers carry their range here (Typer / click check them before the
command runs); whatever else a verb checks, it checks before any work, and every refusal is one line with exit 2
(``EqrlError`` and click's usage errors alike, see ``eqrl_cli/common.py``).
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import existing
from eqrl_offline.ranges import parse_int_set


class Engine(StrEnum):
    local = "local"
    ray = "ray"


class TrainLatent(StrEnum):
    tiled = "tiled"
    full = "full"


def _device(text: str) -> str:
    import re

    if not re.fullmatch(r"cpu|mps|cuda(:\d+)?", text):
        raise typer.BadParameter(f"{text!r}; expected cpu, cuda, cuda:N or mps")
    if text == "cpu":
        return text
    import torch

    if text == "mps" and not torch.backends.mps.is_available():
        raise typer.BadParameter("mps; this machine has no MPS device")
    if text.startswith("cuda"):
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        index = int(text.split(":")[1]) if ":" in text else 0
        if index >= n:
            raise typer.BadParameter(f"{text}; this machine has {n} CUDA device(s)")
    return text


def positive(value: float | None) -> float | None:
    """A float option that must be > 0 (when given)."""
    if value is not None and not (0 < value < float("inf")):
        raise typer.BadParameter(f"{value!r}; expected a number > 0")
    return value


# One help text per flag name, whatever verb takes it (tests/test_cli_vocabulary.py): what differs between verbs (what
# --out holds, a report's file-name pattern, a default) is said in the verb's own description.
HELP = {
    "--adaptor": "an adaptor folder ('eqrl train-offline' or 'train-online')",
    "--base": "K0,C0: the base cell",
    "--batch": "batch size: samples per forward pass",
    "--classifier": "a step classifier folder ('eqrl train-classifier'); its K per state joins the peers' signals",
    "--config": "TOML file with EQRLConfig keys (optionally under \\[eqrl])",
    "--draws": "latent draws per state",
    "--episodes": "a count of episodes",
    "--fidelity": "base-schedule-<task>.json: also write proxy-fidelity-<task>.md/.json",
    "--force": "replace an existing --out (the old one stays until the new one is whole)",
    "--json": "print the result as JSON",
    "--latency-profile": "the modeled time's query latency: measured (this sampler, timed), pi0-openpi-4090, "
                         "pi0-lerobot-4090, pi0-triton-4090, smolvla-lerobot-4090 (eqrl_offline/latency.py names their "
                         "sources), or PREFIX_MS,STEP_MS",
    "--envs": "envs stepped together in one batch of the sampler",
    "--max-steps": "env steps per episode at most",
    "--method": "a method of an eval, repeatable: base | base-zero | fixed:K,C | fixed-zero:K,C | NAME=ADAPTOR_DIR "
                "(schedule heads sampled) | NAME=mode:ADAPTOR_DIR (their mode) | bid:N,K,C | aac:N,K,T; viz trajectory "
                "takes the NAMEs an eval dir lists",
    "--name": "the report's name in its file names (the verb's description gives the pattern and the default)",
    "--out": "what the verb writes (its description says what); an existing one is replaced only with --force",
    "--preset": "an EQRL preset: metaworld | dsrl | steps-only | chunks-only | budget-only | matched-nfe-dsrl | paper-*",
    "--report-dir": "where the verb's reports go (.md with a .json twin)",
    "--resume": "continue an interrupted run in --out exactly where it stopped",
    "--sampler": "frozen sampler checkpoint folder",
    "--scores": "scores.parquet of this store ('eqrl score')",
    "--seed": "seeds every RNG of the run",
    "--set": "KEY=VALUE override of the run's config (repeatable)",
    "--sim": "SIM:TASK, e.g. metaworld:reach-wall-strict-v3, aloha:insertion, or LeRobot's own env: lerobot:pusht, lerobot:aloha/AlohaTransferCube-v0",
    "--steps": "gradient steps",
    "--stride": "score every stride-th frame",
    "--workers": "parallel worker processes on this machine",
}


def renamed(old: str, new: str, old_value, value, default=None):
    """The value of a flag renamed from ``old`` to ``new`` (``old`` stays as a hidden alias for one release): one line
    says so when the old spelling was used; both at once is refused."""
    from .common import out

    if old_value is None:
        return default if value is None else value
    if value is not None:
        raise EqrlError(old, f"given with {new}; {old} is now {new}, pass that alone")
    out.print(f"note: {old} is now {new}")
    return old_value


Force = Annotated[bool, typer.Option("--force", help=HELP["--force"])]
DeviceOpt = Annotated[str, typer.Option("--device", callback=_device, help="torch device: cpu, cuda, cuda:N or mps")]
EngineOpt = Annotated[Engine, typer.Option("--engine", help="local, or ray")]
Address = Annotated[str | None, typer.Option("--address", help="ray: address of an existing cluster (default: a local Ray)")]
SamplerDir = Annotated[Path, typer.Option("--sampler", help=HELP["--sampler"])]
StoreArg = Annotated[Path, typer.Argument(help="store written by 'eqrl ingest'")]
ReportDir = Annotated[Path | None, typer.Option("--report-dir", help=HELP["--report-dir"])]
Seed = Annotated[int, typer.Option("--seed", min=0, help=HELP["--seed"])]
Episodes = Annotated[int, typer.Option("--episodes", min=1, help=HELP["--episodes"])]
Workers = Annotated[int, typer.Option("--workers", min=1, help=HELP["--workers"])]
RawUnits = Annotated[bool, typer.Option("--raw-units", help="a LeRobot policy folder without pre/post-processors takes and "
                                        "returns dataset units as they are (else it is refused)")]
Numerics = Annotated[str | None, typer.Option(
    "--numerics", help="fast: the CPU's own kernels; reproducible: oneMKL's COMPATIBLE branch, the same bits on any "
    "x86-64 CPU, slower (default: EQRL_NUMERICS, else fast)")]
TrustRemoteCode = Annotated[bool, typer.Option(
    "--trust-remote-code", help="let a LeRobot policy folder name code to run (a processor step's class, a tokenizer's "
    "own code); off, such a folder is refused before anything of it loads (docs/SECURITY.md)")]
Cameras = Annotated[list[str], typer.Option("--camera", help="[FEATURE=]CAMERA, repeatable: the scene camera rendered "
                                            "into an image feature (a bare CAMERA is observation.images.CAMERA)")]
TaskText = Annotated[str | None, typer.Option("--task-text", help="the task string a language-conditioned policy reads in "
                                              "the sim (default: the one eqrl record writes, e.g. 'reach wall')")]


def int_set(text: str | None, flag: str, min_value: int | None = None, allow_empty: bool = False) -> list[int]:
    """An integer-set option parsed by the shared grammar; a bad value is an ``EqrlError`` naming ``flag``."""
    return parse_int_set(text, flag, min_value=min_value, allow_empty=allow_empty)


def int_tuple(text: str, flag: str, names: tuple[str, ...]) -> tuple[int, ...]:
    """Exactly ``len(names)`` positive integers, comma-separated, in that order (e.g. ``K0,C0``)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != len(names) or not all(p.isdigit() and int(p) >= 1 for p in parts):
        raise EqrlError(flag, f"{text!r}: expected {','.join(names)}, {len(names)} integers >= 1")
    return tuple(int(p) for p in parts)


def file_label(text: str | None, flag: str) -> str | None:
    """A label that becomes part of a report's file name: letters, digits, '_', '.', '-' (no path separators)."""
    import re

    if text is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", text):
        raise EqrlError(flag, f"{text!r} is not a file-name label (letters, digits, '_', '.', '-')")
    return text


def latent_choice(text: str) -> str:
    """``gaussian``, ``zero`` or ``adaptor:DIR`` (score's latent source)."""
    if text in ("gaussian", "zero"):
        return text
    if text.startswith("adaptor:") and text[len("adaptor:"):]:
        existing(Path(text[len("adaptor:"):]), "--latent", "adaptor folder")
        return text
    raise EqrlError("--latent", f"{text!r} is not gaussian, zero or adaptor:DIR")
