"""EQRLConfig: every knob of the paper (§3, Appendix Tables 1–3), presets, TOML and ``--set`` overrides."""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from eqrl_offline.errors import EqrlError


@dataclass
class EQRLConfig:
    """Hyperparameters, named as in the paper's appendix tables.

    Schedule: base (K0, C0), ranges [Kmin, Kmax], [Cmin, Cmax]; ``elastic_k`` / ``elastic_c`` switch the
    step / chunk dimensions on (DSRL: both off).
    Difficulty: q_std of the critic ensemble at [w_π mode, K̄0, C̄0]; ``signal`` "rank_tanh" (s = tanh(τ r_c)) or
    "raw" (s = tanh(τ d) on the standardized score d); τ = ``prior_scale`` · ``signal_scale``
    (``difficulty_prior_signal_scale``, 1.15 on ALOHA); ``difficulty_weight`` is the alignment-loss weight;
    ``use_difficulty_prior`` off makes K^p = K0, C^p = C0 (budget-only).
    Residuals: authority λ_r and schedule gate g in K̂ = K^p + λ_r g ΔK.
    Budget: NFE band [nfe_lower, nfe_upper → nfe_upper_anneal over nfe_anneal_steps], under-use and saving
    weights, debt tolerance, λ_cost.
    """

    # schedule
    k0: int = 10
    c0: int = 20
    k_min: int = 5
    k_max: int = 15
    c_min: int = 10
    c_max: int = 30
    elastic_k: bool = True
    elastic_c: bool = True
    # actor / critic (SAC)
    action_magnitude: float = 2.0
    num_qs: int = 10
    lr_actor: float = 1e-4
    lr_critic: float = 3e-4
    lr_temp: float = 3e-4
    batch: int = 256
    discount: float = 0.999
    target_entropy: str | float = 0.0  # "auto" = −dim(u)/2
    init_temperature: float = 0.1
    tau_polyak: float = 0.005
    backup_entropy: bool = False  # SAC's −α log π(ũ′|o′) in the critic target; the paper's target (§3.4) omits it
    hidden: int = 256
    # difficulty
    difficulty_source: str = "q_std"
    signal: str = "rank_tanh"  # rank_tanh | raw
    prior_scale: float = 0.65
    signal_scale: float = 1.0
    difficulty_weight: float = 0.045
    use_difficulty_prior: bool = True
    running_momentum: float = 0.01
    residual_authority: float = 1.0  # λ_r
    schedule_gate: float = 1.0  # g
    # budget
    use_budget: bool = True
    nfe_lower: float = 0.28
    nfe_upper: float = 0.50
    nfe_upper_anneal: float = 0.45
    nfe_anneal_steps: int = 0  # 0: anneal over the whole run
    nfe_under_weight: float = 0.35
    nfe_saving_weight: float = 0.08
    budget_debt_tolerance: float = 0.02
    lambda_cost: float = 1.0
    success_bonus: float = 1.0
    # offline proxy reward
    proxy_reward_scale: float = 1.0
    proxy_success_threshold: float = 0.5
    proxy_drift_weight: float = 0.0  # β_drift of the proxy reward (set from the fidelity report's default)
    # loop
    train_steps: int = 500_000
    grad_steps_per_collection: int = 20
    episodes_per_collection: int = 8
    warmup_queries: int = 256
    replay_size: int = 200_000
    checkpoint_every: int = 1000
    log_every: int = 50
    seed: int = 0
    compile_update: str = "auto"  # torch.compile of the SAC losses: auto | on | off (eqrl/compiled.py)
    # bookkeeping
    preset: str = "custom"
    matched_nfe: float | None = None  # matched-nfe-dsrl: the NFE EQRL reached; sets a fixed (K0, C0)

    def resolved_target_entropy(self, action_dim: int) -> float:
        if self.target_entropy == "auto":
            return -action_dim / 2.0
        return float(self.target_entropy)

    @property
    def tau(self) -> float:
        """τ of s = tanh(τ r_c)."""
        return self.prior_scale * self.signal_scale

    def reachable_nfe(self) -> tuple[float, float]:
        """The amortized NFE K/C can reach: K over [k_min, k_max] when elastic, else k0; C likewise."""
        ks = (self.k_min, self.k_max) if self.elastic_k else (self.k0, self.k0)
        cs = (self.c_min, self.c_max) if self.elastic_c else (self.c0, self.c0)
        return ks[0] / cs[1], ks[1] / cs[0]

    def validate(self) -> EQRLConfig:
        if not (1 <= self.k_min <= self.k0 <= self.k_max):
            raise EqrlError("config", f"need 1 <= k_min <= k0 <= k_max, got {self.k_min}, {self.k0}, {self.k_max}")
        if not (1 <= self.c_min <= self.c0 <= self.c_max):
            raise EqrlError("config", f"need 1 <= c_min <= c0 <= c_max, got {self.c_min}, {self.c0}, {self.c_max}")
        if self.signal not in ("rank_tanh", "raw"):
            raise EqrlError("config", f"signal {self.signal!r}; expected rank_tanh or raw")
        if self.difficulty_source != "q_std":
            raise EqrlError("config", f"difficulty_source {self.difficulty_source!r}; only q_std is implemented")
        if self.num_qs < 2:
            raise EqrlError("config", "num_qs must be >= 2 (q_std needs an ensemble)")
        if not (0.0 <= self.schedule_gate <= 1.0):
            raise EqrlError("config", "schedule_gate g must lie in [0, 1]")
        if not (0 < self.nfe_lower <= self.nfe_upper):
            raise EqrlError("config", "need 0 < nfe_lower <= nfe_upper")
        lo, hi = self.reachable_nfe()
        top = max(self.nfe_upper, self.nfe_upper_anneal)
        if self.use_budget and (lo > top or hi < self.nfe_lower):
            raise EqrlError("config", f"the NFE band [{self.nfe_lower}, {self.nfe_upper} -> {self.nfe_upper_anneal}] "
                                      f"cannot be met: K/C reaches only [{lo:.3f}, {hi:.3f}] with elastic_k="
                                      f"{self.elastic_k}, elastic_c={self.elastic_c} (move the band or the bounds)")
        for name in ("batch", "train_steps", "grad_steps_per_collection", "episodes_per_collection", "replay_size",
                     "checkpoint_every", "log_every", "hidden"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise EqrlError("config", f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if not (0 <= self.warmup_queries <= self.replay_size):
            raise EqrlError("config", f"warmup_queries must lie in [0, replay_size], got {self.warmup_queries}")
        for name in ("lr_actor", "lr_critic", "lr_temp", "init_temperature", "action_magnitude"):
            if not getattr(self, name) > 0:
                raise EqrlError("config", f"{name} must be > 0, got {getattr(self, name)!r}")
        if not (0 < self.discount <= 1) or not (0 < self.tau_polyak <= 1):
            raise EqrlError("config", "need 0 < discount <= 1 and 0 < tau_polyak <= 1")
        if self.compile_update not in ("auto", "on", "off"):
            raise EqrlError("config", f"compile_update {self.compile_update!r}; expected auto, on or off")
        if self.target_entropy != "auto" and not isinstance(self.target_entropy, int | float):
            raise EqrlError("config", f"target_entropy {self.target_entropy!r}; expected auto or a number")
        return self


def _paper_offline_real() -> dict:
    return dict(k0=10, c0=20, k_min=5, k_max=15, c_min=10, c_max=30, action_magnitude=2.0, target_entropy=0.0,
                nfe_lower=0.28, nfe_upper=0.50, nfe_upper_anneal=0.45, nfe_under_weight=0.35, nfe_saving_weight=0.08,
                difficulty_weight=0.045, prior_scale=0.65, signal="rank_tanh", train_steps=500_000,
                grad_steps_per_collection=20)


def _libero(*, k_min: int, k_max: int, c_min: int, c_max: int, nfe_lower: float, nfe_upper: float,
            nfe_upper_anneal: float, nfe_under_weight: float, nfe_saving_weight: float, difficulty_weight: float,
            prior_scale: float, signal: str) -> dict:
    """A column of Appendix Table 2 (LIBERO-90), by the config's own key names."""
    return dict(k0=10, c0=20, k_min=k_min, k_max=k_max, c_min=c_min, c_max=c_max, action_magnitude=1.0,
                target_entropy="auto", nfe_lower=nfe_lower, nfe_upper=nfe_upper, nfe_upper_anneal=nfe_upper_anneal,
                nfe_under_weight=nfe_under_weight, nfe_saving_weight=nfe_saving_weight,
                difficulty_weight=difficulty_weight, prior_scale=prior_scale, signal=signal, train_steps=500_000,
                grad_steps_per_collection=20)


PRESETS: dict[str, dict[str, Any]] = {
    # Appendix Table 1 (real robot, offline column)
    "paper-offline-real": _paper_offline_real(),
    # Appendix Table 2 (LIBERO-90)
    "paper-libero-t55": _libero(k_min=4, k_max=14, c_min=16, c_max=42, nfe_lower=0.34, nfe_upper=0.50, nfe_upper_anneal=0.40,
                                nfe_under_weight=0.55, nfe_saving_weight=0.018, difficulty_weight=0.024, prior_scale=0.82,
                                signal="rank_tanh"),
    "paper-libero-t10": _libero(k_min=3, k_max=15, c_min=16, c_max=44, nfe_lower=0.28, nfe_upper=0.50, nfe_upper_anneal=0.39,
                                nfe_under_weight=0.35, nfe_saving_weight=0.09, difficulty_weight=0.06, prior_scale=0.80,
                                signal="raw"),
    "paper-libero-t57": _libero(k_min=3, k_max=15, c_min=10, c_max=40, nfe_lower=0.28, nfe_upper=0.50, nfe_upper_anneal=0.50,
                                nfe_under_weight=0.35, nfe_saving_weight=0.06, difficulty_weight=0.06, prior_scale=0.75,
                                signal="rank_tanh"),
    "paper-libero-t59": _libero(k_min=3, k_max=15, c_min=16, c_max=44, nfe_lower=0.28, nfe_upper=0.50, nfe_upper_anneal=0.50,
                                nfe_under_weight=0.35, nfe_saving_weight=0.12, difficulty_weight=0.06, prior_scale=0.85,
                                signal="raw"),
    # Appendix Table 3 (ALOHA transfer_cube)
    "paper-aloha": dict(k0=10, c0=50, k_min=3, k_max=13, c_min=35, c_max=50, action_magnitude=2.0, target_entropy=0.0,
                        nfe_lower=0.08, nfe_upper=0.20, nfe_upper_anneal=0.17, nfe_under_weight=0.25,
                        nfe_saving_weight=0.09, difficulty_weight=0.045, prior_scale=0.75, signal="raw",
                        signal_scale=1.15, train_steps=3_000_000, grad_steps_per_collection=20),
}

# Our default on Meta-World (state-based sampler, H = 50): tuned on training seeds only.
# λ_cost and the band were chosen by the training-episode NFE landing in the band and, closed loop, on the
# tuning seeds (eval seed index 9), never on the report seeds 0-2.
PRESETS["metaworld"] = dict(
    k0=10, c0=20, k_min=2, k_max=15, c_min=5, c_max=40, action_magnitude=2.0, target_entropy="auto",
    nfe_lower=0.25, nfe_upper=0.35, lambda_cost=25.0, nfe_upper_anneal=0.30, nfe_under_weight=0.35, nfe_saving_weight=0.08,
    difficulty_weight=0.045, prior_scale=0.65, signal="rank_tanh", train_steps=3000, grad_steps_per_collection=20,
    batch=256, num_qs=10, hidden=128, proxy_drift_weight=1.0, proxy_success_threshold=0.3, episodes_per_collection=32,
)

_BASELINE_OFF = dict(elastic_k=False, elastic_c=False, use_budget=False, use_difficulty_prior=False, difficulty_weight=0.0)
PRESETS["dsrl"] = {**PRESETS["metaworld"], **_BASELINE_OFF}
PRESETS["steps-only"] = {**PRESETS["metaworld"], "elastic_c": False}
PRESETS["chunks-only"] = {**PRESETS["metaworld"], "elastic_k": False}
PRESETS["budget-only"] = {**PRESETS["metaworld"], "use_difficulty_prior": False, "difficulty_weight": 0.0}
PRESETS["matched-nfe-dsrl"] = {**PRESETS["dsrl"], "matched_nfe": 0.3}


def matched_schedule(nfe: float, k0: int, c_options: range) -> tuple[int, int]:
    """The fixed (K, C) with K/C closest to ``nfe``, keeping C in range and K >= 1 (matched-NFE DSRL)."""
    best = min(((max(1, round(nfe * c)), c) for c in c_options), key=lambda kc: (abs(kc[0] / kc[1] - nfe), abs(kc[0] - k0)))
    return best


def _coerce(name: str, text: str, current: Any) -> Any:
    if isinstance(current, bool):
        if text.lower() in ("true", "1", "yes"):
            return True
        if text.lower() in ("false", "0", "no"):
            return False
        raise EqrlError("--set", f"{name}={text!r}: expected true or false")
    if isinstance(current, int) and not isinstance(current, bool):
        try:
            return int(text)
        except ValueError:
            raise EqrlError("--set", f"{name}={text!r}: expected an integer") from None
    if isinstance(current, float):
        try:
            return float(text)
        except ValueError:
            raise EqrlError("--set", f"{name}={text!r}: expected a number") from None
    if name == "target_entropy":
        if text == "auto":
            return text
        try:
            return float(text)
        except ValueError:
            raise EqrlError("--set", f"{name}={text!r}: expected auto or a number") from None
    if current is None:
        try:
            return float(text)
        except ValueError:
            return None if text.lower() == "none" else text
    return text


def build_config(preset: str = "metaworld", toml_path: Path | None = None, overrides: list[str] | None = None) -> EQRLConfig:
    """Preset, then a TOML file's keys, then ``--set key=value`` pairs; unknown keys are refused by name."""
    if preset not in PRESETS:
        raise EqrlError("--preset", f"{preset!r} is unknown; presets: {', '.join(PRESETS)}")
    values = {**PRESETS[preset], "preset": preset}
    names = {f.name for f in dataclasses.fields(EQRLConfig)}
    if toml_path is not None:
        try:
            data = tomllib.loads(Path(toml_path).read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise EqrlError(toml_path, f"not a readable TOML config ({e})") from None
        data = data.get("eqrl", data)
        for k in data:
            if k not in names:
                raise EqrlError(toml_path, f"unknown config key {k!r}")
        values.update(data)
    cfg = EQRLConfig(**values)
    for item in overrides or []:
        if "=" not in item:
            raise EqrlError("--set", f"{item!r} is not key=value")
        k, v = item.split("=", 1)
        if k not in names:
            raise EqrlError("--set", f"unknown config key {k!r}")
        setattr(cfg, k, _coerce(k, v, getattr(cfg, k)))
    if cfg.matched_nfe is not None and not (cfg.elastic_k or cfg.elastic_c):
        cfg.k0, cfg.c0 = matched_schedule(cfg.matched_nfe, cfg.k0, range(cfg.c_min, cfg.c_max + 1))
        cfg.k_min, cfg.k_max = min(cfg.k_min, cfg.k0), max(cfg.k_max, cfg.k0)
    return cfg.validate()


def config_dict(cfg: EQRLConfig) -> dict:
    return asdict(cfg)


def config_from_dict(d: dict, where: str | Path) -> EQRLConfig:
    names = {f.name for f in dataclasses.fields(EQRLConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise EqrlError(where, f"unknown config key {unknown[0]!r}")
    return EQRLConfig(**d).validate()

