"""``classifier-steps``: a difficulty classifier that picks the denoising steps per state, trained offline on the proxy
(DA-SIP-style, arXiv 2511.20906: a classifier of the state's difficulty sets the step budget; no RL, no critic).

Labels come from a scores table (``eqrl score``: chunks at every (K, C) against the expert, several latent draws per
state). At C = C0, with R̄(o, K) the per-query proxy reward (R_proxy, ``proxy/metrics.py``) over the state's draws:
the best draw with the drift term (``label="best"``, the proxy variant ``best_of_draws_drift`` that ranks the fixed
cells like closed-loop success on the wall testbed, ``reports/proxy-fidelity-*``, and the one ``eqrl recommend``
uses), or the mean over draws without it (``label="mean"``, the offline MDP's expected reward under Gaussian w),

    K*(o) = min{K : R̄(o, K) ≥ max_K' R̄(o, K') − δ · (max_K' R̄(o, K') − min_K' R̄(o, K'))}

the fewest steps within a fraction δ of the state's best. A small MLP p(K | o) is fit to K*(o) by cross-entropy.
At eval, with the knob q ∈ (0, 1]:

    K(o) = min{K : Σ_{K' ≤ K} p(K' | o) ≥ q},    C = C0,    w ~ N(0, I)

q = 0.5 takes the median class; a larger q spends more steps (the sweep over q traces a success–NFE frontier). NFE is
K per query; the classifier itself (an MLP on the state) is not counted.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import polars as pl
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from eqrl_offline.eqrl.policy import QueryDecision
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import file_digest
from eqrl_offline.proxy.metrics import ProxyConfig, query_reward

KIND = "eqrl-step-classifier"
CONFIG, WEIGHTS = "config.json", "model.safetensors"


@dataclass
class ClassifierConfig:
    c0: int = 20
    delta: float = 0.1
    steps: int = 2000
    hidden: int = 128
    batch: int = 256
    lr: float = 1e-3
    seed: int = 0
    label: str = "best"  # R̄ over a state's draws: "best" (best draw, drift weight 1) or "mean" (mean, no drift)

    def validate(self) -> None:
        if self.label not in ("best", "mean"):
            raise EqrlError("--label-rule", f"{self.label!r}: expected best or mean")
        if not 0.0 <= self.delta < 1.0:
            raise EqrlError("--delta", f"{self.delta}: expected a fraction in [0, 1)")
        for flag, v in (("--steps", self.steps), ("--hidden", self.hidden), ("--batch", self.batch), ("--c0", self.c0)):
            if v < 1:
                raise EqrlError(flag, f"{v}: expected a positive integer")


def step_labels(scores: pl.DataFrame, c0: int, horizon: int, delta: float,
                label: str = "best") -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Per scored state row: the index into ``ks`` of K*(o) (the equation above); returns (rows, labels, ks)."""
    d = scores.filter(pl.col("C") == c0)
    if d.height == 0:
        raise EqrlError("--c0", f"the scores have no rows at C = {c0}; scored C: {sorted(set(scores['C'].to_list()))}")
    ks = sorted(set(d["K"].to_list()))
    if len(ks) < 2:
        raise EqrlError("--scores", f"only K = {ks} was scored at C = {c0}; a step classifier needs at least two K")
    proxy = ProxyConfig(drift_weight=1.0 if label == "best" else 0.0)
    r = query_reward(d["sum"].to_numpy(), horizon, proxy, np.nan_to_num(d["drift"].to_numpy()))
    stat = pl.col("r").max() if label == "best" else pl.col("r").mean()
    per = (d.with_columns(pl.Series("r", r)).group_by("row", "K").agg(stat)
           .pivot(on="K", index="row", values="r").sort("row"))
    rows = per["row"].to_numpy()
    rbar = np.stack([per[str(k)].to_numpy() for k in ks], axis=1)  # (states, len(ks))
    best, worst = rbar.max(axis=1, keepdims=True), rbar.min(axis=1, keepdims=True)
    ok = rbar >= best - delta * (best - worst)
    return rows, ok.argmax(axis=1), ks


class StepNet(nn.Module):
    def __init__(self, obs_dim: int, classes: int, hidden: int):
        super().__init__()
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, classes))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net((obs - self.obs_mean) / self.obs_std)


def fit(states: np.ndarray, labels: np.ndarray, classes: int, cfg: ClassifierConfig) -> tuple[StepNet, dict]:
    """Cross-entropy on (o, K*(o)), minibatches drawn from a seeded generator; the held-out 10 % give an accuracy."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(states))
    n_val = max(1, len(states) // 10)
    val, train = order[:n_val], order[n_val:]
    net = StepNet(states.shape[1], classes, cfg.hidden)
    x = torch.as_tensor(states, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.long)
    net.obs_mean.copy_(x[train].mean(0))
    net.obs_std.copy_(x[train].std(0).clamp_min(1e-6))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, fused=True)  # the same bits on every CPU (numerics.py)
    for _ in range(cfg.steps):
        idx = torch.as_tensor(rng.choice(train, size=min(cfg.batch, len(train))))
        loss = nn.functional.cross_entropy(net(x[idx]), y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        acc = float((net(x[val]).argmax(1) == y[val]).float().mean())
        majority = float(np.bincount(labels[train], minlength=classes).argmax())
        acc_majority = float((y[val] == majority).float().mean())
    return net, {"final_loss": float(loss.detach()), "val_accuracy": acc, "val_accuracy_majority_class": acc_majority,
                 "val_states": int(n_val)}


def train_step_classifier(states: np.ndarray, scores: pl.DataFrame, meta: dict, out: Path, cfg: ClassifierConfig,
                          force: bool = False) -> dict:
    """Labels from the scores, the fit, and the folder (safetensors + JSON) published by one rename."""
    from eqrl_offline.fsutil import atomic_dir, write_json_atomic

    rows, labels, ks = step_labels(scores, cfg.c0, int(meta["horizon"]), cfg.delta, cfg.label)
    net, fit_info = fit(states[rows], labels, len(ks), cfg)
    doc = {"kind": KIND, "ks": ks, "c0": cfg.c0, "obs_dim": int(states.shape[1]), "sampler_id": meta["sampler_id"],
           "store_fingerprint": meta["store_fingerprint"], "config": asdict(cfg), "states": int(len(rows)),
           "label_counts": {str(k): int((labels == i).sum()) for i, k in enumerate(ks)}, **fit_info}
    with atomic_dir(Path(out), force=force) as tmp:
        save_file({k: v.contiguous() for k, v in net.state_dict().items()}, tmp / WEIGHTS)
        write_json_atomic(tmp / CONFIG, doc)
    return doc


def train_from_files(store_path: Path, scores_path: Path, out: Path, cfg: ClassifierConfig, force: bool = False) -> dict:
    """Every option and input checked before any work, then :func:`train_step_classifier`."""
    from eqrl_offline.data import Store
    from eqrl_offline.fsutil import check_out
    from eqrl_offline.proxy.score import read_meta, read_scores

    cfg.validate()
    check_out(Path(out), force=force, kind="dir")
    st = Store(store_path)
    meta = read_meta(Path(scores_path))
    if meta.get("store_fingerprint") != st.fingerprint:
        raise EqrlError(scores_path, f"was scored on another store ({meta.get('store')}), not {st.path}")
    if cfg.c0 not in meta.get("grid", {}).get("C", []):
        raise EqrlError("--c0", f"{cfg.c0} is not a scored C; the scores have C {meta.get('grid', {}).get('C')}")
    return train_step_classifier(st.states(), read_scores(Path(scores_path)), meta, out, cfg, force=force)


def classifier_digest(path: str | Path) -> str:
    """sha256 of a step classifier's weights (16 hex digits), as ``policy_io.adaptor_digest`` for an adaptor: what an
    eval log records to say which classifier a ``classifier-steps`` method read."""
    return file_digest(Path(path) / WEIGHTS)


def step_classifier_config(path: Path) -> dict | None:
    """The folder's config.json when it is a step classifier's, else None."""
    p = Path(path) / CONFIG
    try:
        doc = json.loads(p.read_text()) if p.is_file() else None
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("kind") == KIND else None


def load_step_classifier(path: Path) -> tuple[StepNet, dict]:
    path = Path(path)
    for name in (CONFIG, WEIGHTS):
        if not (path / name).is_file():
            raise EqrlError(path / name, "missing; a step classifier folder is written by 'eqrl train-classifier'")
    doc = json.loads((path / CONFIG).read_text())
    if doc.get("kind") != KIND:
        raise EqrlError(path / CONFIG, f"kind {doc.get('kind')!r}; expected {KIND!r}")
    net = StepNet(int(doc["obs_dim"]), len(doc["ks"]), int(doc["config"]["hidden"]))
    net.load_state_dict(load_file(str(path / WEIGHTS)))
    return net.eval(), doc


def k_from_probs(probs: np.ndarray, ks: list[int], q: float) -> np.ndarray:
    """K(o) = min{K : Σ_{K' ≤ K} p(K' | o) ≥ q} per row of (B, len(ks)) class probabilities."""
    reach = np.cumsum(np.asarray(probs, dtype=np.float64), axis=1) >= q - 1e-6  # float32 softmax sums fall short of 1
    reach[:, -1] = True
    return np.asarray(ks)[reach.argmax(axis=1)]


@dataclass
class ClassifierSteps:
    """The eval scheduler: K from the classifier at level q, C = C0, Gaussian w (the base policy's prior)."""

    path: str
    q: float = 0.5
    sampler: object = None
    name: str = ""

    def __post_init__(self):
        if not 0.0 < self.q <= 1.0:
            raise EqrlError("--method", f"classifier-steps level q = {self.q}: expected 0 < q <= 1")
        self.net, self.doc = load_step_classifier(Path(self.path))
        if self.sampler is not None and self.doc["sampler_id"] != self.sampler.sampler_id:
            raise EqrlError(self.path, f"was trained on scores of sampler {self.doc['sampler_id']}, not "
                                       f"{self.sampler.sampler_id}")
        if self.sampler is not None and self.doc["obs_dim"] != self.sampler.obs_dim:
            raise EqrlError(self.path, f"takes {self.doc['obs_dim']}-d states; the sampler takes {self.sampler.obs_dim}")

    @property
    def C(self) -> int:
        return int(self.doc["c0"])

    def decide(self, obs: np.ndarray, rng: np.random.Generator) -> QueryDecision:
        with torch.no_grad():
            p = torch.softmax(self.net(torch.as_tensor(obs, dtype=torch.float32)), dim=1).numpy()
        k = k_from_probs(p, self.doc["ks"], self.q)
        b = len(obs)
        return QueryDecision(w=self.sampler.gaussian_latent(rng, b), K=k, C=np.full(b, self.C), s=np.zeros(b),
                             q_std=np.zeros(b))
