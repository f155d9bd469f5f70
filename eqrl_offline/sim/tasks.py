"""Task names: ``SIM:TASK`` specs, the Meta-World task under a ``-strict-v3`` wall variant (and its harder variants),
and the task string a language-conditioned policy reads. Pure string logic, shared by the envs and the experts."""

from __future__ import annotations

from eqrl_offline.errors import EqrlError


def parse_sim(spec: str, flag: str = "--sim") -> tuple[str, str]:
    """``"metaworld:peg-insert-side-v3"`` -> ("metaworld", "peg-insert-side-v3"); the -v3 suffix is optional.
    ``"lerobot:aloha/AlohaTransferCube-v0"`` -> ("lerobot", "aloha/AlohaTransferCube-v0"): LeRobot's own env."""
    if ":" not in spec:
        raise EqrlError(flag, f"{spec!r} is not of the form SIM:TASK, e.g. metaworld:peg-insert-side-v3")
    sim, task = spec.split(":", 1)
    if sim == "metaworld" and not task.endswith("-v3"):
        task = f"{task}-v3"
    if sim not in ("metaworld", "aloha", "lerobot"):
        raise EqrlError(flag, f"simulator {sim!r} is unknown; expected metaworld, aloha or lerobot "
                              "(LeRobot's own envs: lerobot:<env_type>[/<task>])")
    return sim, task


STRICT_SUFFIX = "-strict-v3"
# Harder wall tasks, made by design: ``<wall task>-<variant>-strict-v3`` (e.g. ``reach-wall-tight-strict-v3``).
# ``branch_back``: the expert's branch point B this far in front of the wall (sim/strategies.py; 7 cm on reach-wall),
# so a blend of its two diagonals meets the wall within a few steps; ``hand_init_y``: the hand starts at this y
# (Meta-World: 0.6), a longer approach in free space before the wall; ``act_noise``: the std of Gaussian noise on every
# executed action (``sim/metaworld_env.ActuationNoise``), which an open-loop chunk cannot correct.
WALL_VARIANTS = {"tight": {"branch_back": 0.045}, "far": {"hand_init_y": 0.45},
                 "far-tight": {"branch_back": 0.045, "hand_init_y": 0.45},
                 "noisy": {"act_noise": 0.1}, "mild-noisy": {"act_noise": 0.05},
                 "faint-noisy": {"act_noise": 0.03},
                 "far-tight-noisy": {"branch_back": 0.045, "hand_init_y": 0.45, "act_noise": 0.1}}


def task_variant(task: str) -> tuple[str, dict]:
    """``"reach-wall-far-tight-strict-v3"`` -> ``("far-tight", {...})``; ``("", {})`` for a task without a variant."""
    if task.endswith(STRICT_SUFFIX):
        stem = task.removesuffix(STRICT_SUFFIX)
        for name in sorted(WALL_VARIANTS, key=len, reverse=True):
            if stem.endswith(f"-{name}"):
                return name, WALL_VARIANTS[name]
    return "", {}


def base_task(task: str) -> str:
    """The Meta-World task under a variant: ``"reach-wall-strict-v3"`` (or ``"reach-wall-tight-strict-v3"``) ->
    ``"reach-wall-v3"``."""
    if not task.endswith(STRICT_SUFFIX):
        return task
    variant, _ = task_variant(task)
    return task.removesuffix(STRICT_SUFFIX).removesuffix(f"-{variant}" if variant else "") + "-v3"


def task_text(task: str) -> str:
    """The task string ``eqrl record`` writes for every frame, and ``eval --sim`` gives a language-conditioned policy:
    ``"reach-wall-strict-v3"`` -> ``"reach wall"``."""
    return base_task(task).removesuffix("-v3").replace("-", " ")
