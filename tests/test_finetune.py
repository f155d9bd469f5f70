"""eqrl finetune (the paper's NOISE and SDE baselines): the stochastic chain's log-probabilities against a direct
Gaussian computation, flow-sde at a = 0 against the ODE sampler, PPO's first ratio and the KL to the start, the
group-relative advantage, and short runs through the CLI (a sampler eval reads, exact resume, bad input)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from eqrl_cli.main import app
from eqrl_offline.finetune.ppo import Batch, group_advantages, ppo_loss, update
from eqrl_offline.finetune.stochastic import FlowPolicy, StochasticSampler, sde_sigma
from eqrl_offline.sampler.flow import FlowConfig, FlowSampler, Normalizer, VelocityNet

REPO = Path(__file__).resolve().parents[1]
SAMPLER = REPO / "models" / "reach-wall-strict-v3-full"


def _policy(method: str, latent: str = "full", k: int = 4, a: float = 0.5, seed: int = 0) -> FlowPolicy:
    cfg = FlowConfig(obs_dim=5, action_dim=2, horizon=3, latent=latent, hidden=16, layers=1, tau_embed=8)
    torch.manual_seed(seed)
    net = VelocityNet(cfg)
    norm = Normalizer(torch.randn(5), torch.rand(5) + 0.5, torch.randn(2), torch.rand(2) + 0.5)
    import copy

    pol = FlowPolicy(cfg, net, copy.deepcopy(net), norm, method, k, noise_level=a, sigma_min=0.05, sigma_max=0.3)
    if pol.noise is not None:  # a noise net that is not constant, so σ differs per state, time and entry
        torch.nn.init.normal_(pol.noise.body[-1].weight, std=0.5)
    return pol


def _w(pol: FlowPolicy, b: int = 6, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, pol.k + 1, pol.cfg.horizon, pol.cfg.action_dim, generator=g)


@pytest.mark.parametrize("method", ["flow-sde", "flow-noise"])
def test_each_steps_log_probability_is_the_gaussian_density_of_the_step_taken(method):
    pol = _policy(method)
    obs_n, w = torch.randn(6, 5), _w(pol)
    with torch.no_grad():
        xs = pol.chain(obs_n, w)
        lp, kl = pol.step_logprobs(obs_n, xs)
    assert lp.shape == (6, pol.k) and torch.equal(kl, torch.zeros_like(kl))  # θ = θ_ref before any update
    dt = 1.0 / pol.k
    for i in range(pol.k):
        tau = 1.0 - i * dt
        with torch.no_grad():
            v = pol.net(obs_n, torch.full((6,), tau), xs[:, i])
            sig = pol.noise(obs_n, torch.full((6,), tau)) if pol.noise is not None else None
        if method == "flow-sde":  # Flow-GRPO's step, written out: σ_τ = a √(τ'/(1 − τ')), τ' = min(τ, 1 − Δ)
            t = min(tau, 1 - dt)
            s = 0.5 * math.sqrt(t / (1 - t))
            mean = xs[:, i] - dt * (v + s**2 / (2 * tau) * (xs[:, i] + (1 - tau) * v))
            std = torch.full_like(mean, s * math.sqrt(dt))
        else:
            mean = xs[:, i] - dt * v
            std = sig
            assert float(std.min()) >= 0.05 and float(std.max()) <= 0.3 and float(std.std()) > 0
        direct = torch.distributions.Normal(mean, std).log_prob(xs[:, i + 1]).flatten(1).sum(-1)
        torch.testing.assert_close(lp[:, i], direct, rtol=1e-5, atol=1e-4)
        # the step taken is μ + σ ξ with ξ = w_{i+1}: its density is that of ξ, less Σ log σ
        via_xi = (-0.5 * w[:, i + 1] ** 2 - torch.log(std) - 0.5 * math.log(2 * math.pi)).flatten(1).sum(-1)
        torch.testing.assert_close(lp[:, i], via_xi, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("latent", ["full", "tiled"])
def test_flow_sde_at_noise_level_zero_is_the_ode_samplers_chunk_exactly(latent):
    pol = _policy("flow-sde", latent=latent, k=5, a=0.0)
    ode = FlowSampler(pol.cfg, pol.net, pol.norm)
    obs = np.random.default_rng(0).standard_normal((4, 5)).astype(np.float32)
    w = _w(pol, 4).numpy()
    w0 = w[:, 0, 0] if latent == "tiled" else w[:, 0]
    chunk = StochasticSampler(pol).sample(obs, w, 5)
    assert chunk.shape == (4, 3, 2) and np.array_equal(chunk, ode.sample(obs, w0, 5))
    assert sde_sigma(1.0, 0.2, 0.0) == 0.0 and sde_sigma(1.0, 0.2, 0.5) == pytest.approx(0.5 * math.sqrt(0.8 / 0.2))
    # with noise the chunk moves, and it is still a deterministic function of (o, w)
    noisy = StochasticSampler(_policy("flow-sde", latent=latent, k=5, a=0.5))
    assert not np.allclose(noisy.sample(obs, w, 5), chunk) and np.array_equal(noisy.sample(obs, w, 5), noisy.sample(obs, w, 5))
    with pytest.raises(ValueError, match="K = 5"):
        noisy.sample(obs, w, 3)


def test_the_group_relative_advantage_centres_and_scales_each_group():
    adv = group_advantages(np.array([1, 0, 0, 0, 1, 1, 1, 1, 0, 1]), group=2)
    assert adv.shape == (10,)
    a = group_advantages(np.array([1, 0, 0, 0]), group=4)
    np.testing.assert_allclose(a, (np.array([1, 0, 0, 0]) - 0.25) / (math.sqrt(0.1875) + 1e-6))
    assert np.all(group_advantages(np.array([1, 1, 0, 0]), group=2) == 0)  # a uniform group carries no signal


@pytest.mark.parametrize("method", ["flow-sde", "flow-noise"])
def test_the_ppo_ratio_is_one_on_the_first_epoch_and_the_update_moves_the_weights(method):
    pol = _policy(method)
    obs_n, w = torch.randn(8, 5), _w(pol, 8)
    adv = torch.tensor([1.0, -1.0] * 4)
    with torch.no_grad():
        xs = pol.chain(obs_n, w)
        old, _ = pol.step_logprobs(obs_n, xs)
    lp, kl = pol.step_logprobs(obs_n, xs)
    loss, stats = ppo_loss(lp, old, adv, kl, clip=0.1, beta=0.01)
    assert stats["ratio_mean"] == 1.0 and stats["clip_frac"] == 0.0 and stats["kl_ref"] == 0.0
    # one epoch over one minibatch: the ratio it saw was 1; after it the weights moved and the KL to the start is > 0
    before = [p.detach().clone() for p in pol.net.parameters()]
    params = [p for p in pol.parameters() if p.requires_grad]
    out = update(pol, torch.optim.Adam(params, lr=1e-3), Batch(obs_n, w, adv), epochs=1, minibatch=8, clip=0.1,
                 beta=0.01, max_grad_norm=1.0, rng=np.random.default_rng(0))
    assert out["ratio_mean"] == pytest.approx(1.0, abs=1e-6) and out["minibatches"] == 1 and out["chains"] == 8
    assert any(not torch.equal(a, b) for a, b in zip(before, pol.net.parameters(), strict=True))
    with torch.no_grad():
        _, kl_after = pol.step_logprobs(obs_n, xs)
    assert float(kl_after.mean()) > 0
    assert all(torch.equal(a, b) for a, b in zip(before, pol.ref.parameters(), strict=True))  # the start stays frozen
    # all-zero advantages: nothing to learn from, no step taken
    assert update(pol, torch.optim.Adam(params), Batch(obs_n, w, torch.zeros(8)), 2, 4, 0.1, 0.01, 1.0,
                  np.random.default_rng(0))["minibatches"] == 0


ARGS = ["--sim", "metaworld:reach-wall-strict", "--sampler", str(SAMPLER), "--base", "5,20", "--max-steps", "40",
        "--eval-episodes", "2", "--set", "group=2", "--set", "groups=1", "--set", "minibatch=8"]


def test_finetune_refuses_bad_input_in_one_line_before_any_rollout(tmp_path, shared_fixtures):
    out = tmp_path / "o"
    base = ["finetune", *ARGS, "--out", str(out)]
    lerobot = shared_fixtures / "lerobot_diffusion_envstate"
    cases = [(["--noise-level", "-0.1"], "--noise-level: -0.1; expected a number > 0"),
             (["--algorithm", "flow-noise", "--noise-level", "-1"], "--noise-level: -1.0; expected a number >= 0"),
             (["--env-steps", "0"], "--env-steps: 0"), (["--base", "5,60"], "C = 60; expected 1 <= C"),
             (["--base", "1,20"], "K = 1; expected K >= 2"), (["--base", "ten"], "--base: 'ten'"),
             (["--algorithm", "ppo"], "--algorithm: 'ppo'"), (["--set", "lr=fast"], "expected a float for lr"),
             (["--set", "k=3"], "expected key=value with key one of"), (["--set", "group=1"], "at least 2 episodes"),
             (["--sampler", str(lerobot)], "needs a GPU to fine-tune"),
             (["--sampler", str(tmp_path / "nope")], "no such sampler folder"),
             (["--sim", "aloha:insertion"], "fine-tuning runs on Meta-World"),
             (["--sim", "metaworld:push-wall-strict"], "was trained on reach-wall-strict-v3"),
             (["--seed", "30"], "--seed: 30; expected 0 to 29"), (["--set", "kl=nan"], "expected a finite number"),
             (["--resume"], "does not exist; nothing to --resume")]
    for extra, want in cases:
        r = CliRunner().invoke(app, [*base, *extra])
        errors = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
        assert r.exit_code == 2 and len(errors) == 1 and want in errors[0], (extra, r.output)
        assert not out.exists()


@pytest.mark.parametrize("method", ["flow-sde", "flow-noise"])
def test_a_short_run_writes_a_sampler_that_eval_reads_and_resumes_exactly(tmp_path, method):
    """The tiled reach-wall sampler at (10, 10) succeeds now and then, so its groups of 2 episodes sometimes differ and
    PPO steps: the resumed run must restore the weights, the noise net, the optimizer moments and both RNGs."""
    from eqrl_offline.finetune.io import run_to_folder
    from eqrl_offline.finetune.loop import FinetuneSpec, build_finetune_config

    tiled = REPO / "models" / "reach-wall-strict-v3-tiled"

    def spec():
        cfg = build_finetune_config(method, (10, 10), ["group=2", "groups=2", "minibatch=16"], seed=1)
        return FinetuneSpec("reach-wall-strict-v3", str(tiled), cfg, env_steps=1500, eval_every=500, eval_episodes=2,
                            max_steps=200)

    whole = run_to_folder(spec(), tmp_path / "whole")
    steps = [p["env_steps"] for p in whole["curve"]]
    assert steps[0] == 0 and steps[-1] == whole["env_steps"] >= 1500 and len(steps) >= 3
    assert whole["updates"] > 0  # PPO stepped: some group had one success and one failure
    assert sorted(int(p.name) for p in (tmp_path / "whole" / "checkpoints").iterdir()) == steps
    rec = json.loads((tmp_path / "whole" / "finetune.json").read_text())
    assert rec["final"] is True and rec["method"] == method and rec["base"] == [10, 10]
    assert rec["finetuned_from"]["folder"] == str(tiled)
    assert json.loads((tmp_path / "whole" / "metrics.json").read_text())["sim_task"] == "reach-wall-strict-v3"
    assert (tmp_path / "whole" / "model.safetensors").read_bytes() != (tiled / "model.safetensors").read_bytes()
    # the folder is a sampler: eval reads it, on the curve's own held-out episodes (eval seed 0, Gaussian w)
    ev = tmp_path / "ev"
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(tmp_path / "whole"),
                                 "--method", "fixed:10,10", "--episodes", "2", "--max-steps", "200", "--out", str(ev)])
    assert r.exit_code == 0, r.output
    assert json.loads((ev / "summary.json").read_text())["methods"]["fixed:10,10"]["success"] == whole["curve"][-1]["success"]
    seen = []

    def stop_after_two(p):
        seen.append(p)
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_to_folder(spec(), tmp_path / "cut", on_point=stop_after_two)
    cut = json.loads((tmp_path / "cut" / "finetune.json").read_text())
    assert cut["final"] is False and cut["env_steps"] == seen[1]["env_steps"] and not (tmp_path / "cut" / "curve.json").exists()
    r = CliRunner().invoke(app, ["eval", "--sim", "metaworld:reach-wall-strict", "--sampler", str(tmp_path / "cut"),
                                 "--method", "base", "--episodes", "1", "--out", str(tmp_path / "ev2")])
    assert r.exit_code == 2 and "unfinished fine-tuning run" in r.output
    resumed = run_to_folder(spec(), tmp_path / "cut", resume=True)
    assert resumed["curve"] == whole["curve"] and resumed["updates"] == whole["updates"]
    for f in ("model.safetensors", "finetune_state.safetensors"):
        assert (tmp_path / "cut" / f).read_bytes() == (tmp_path / "whole" / f).read_bytes()
    with pytest.raises(Exception, match="nothing to --resume"):
        run_to_folder(spec(), tmp_path / "cut", resume=True)
    # --force over a finished run starts afresh: none of the old run's checkpoints are carried into the new folder
    short = spec()
    short.env_steps, short.eval_every = 400, 400
    run_to_folder(short, tmp_path / "whole", force=True)
    assert len(list((tmp_path / "whole" / "checkpoints").iterdir())) == 2


def test_the_sign_flip_p_and_the_summary_over_seeds(tmp_path):
    from eqrl_offline.analysis.finetune import read_run, sign_flip_p, summarize_runs

    assert sign_flip_p([0.1, 0.2, 0.3]) == 1 / 8  # every seed up: the floor of 3 seeds
    assert sign_flip_p([0.3, -0.1, 0.2]) == 2 / 8  # flips of the -0.1 seed and none reach the mean: 2 of 8
    assert sign_flip_p([-0.1, -0.2, -0.3]) == 1.0
    runs = [{"method": "flow-sde", "seed": s, "start": 0.3, "final": f, "auc": 0.5, "env_steps": 100}
            for s, f in ((0, 0.5), (1, 0.2), (2, 0.6))]
    s = summarize_runs(runs)["flow-sde"]
    assert s["improved"] == 2 and s["delta_mean"] == pytest.approx(0.4 / 3) and s["delta_min"] == pytest.approx(-0.1)
    assert s["p_floor"] == 1 / 8 and s["seeds"] == [0, 1, 2]
    with pytest.raises(Exception, match="has no curve.json"):
        read_run(tmp_path)
    (tmp_path / "curve.json").write_text("{}")
    with pytest.raises(Exception, match="not a fine-tuning curve"):
        read_run(tmp_path)


@pytest.mark.slow
@pytest.mark.learning  # about 8 min here: `make test-learning`
def test_fine_tuning_the_flow_weights_raises_success_where_the_start_fails_often(tmp_path):
    """The tiled-latent reach-wall sampler at (K, C) = (10, 10): its deterministic ODE succeeds on about a third of the
    held-out episodes. A short run of each method (12,000 env steps: two collections of 4 groups of 8 episodes) must
    raise the ODE's success on the same 20 episodes by >= 0.10 on average over 3 training seeds, and on at least 2 of
    the 3. Measured with the longer runs of reports/finetune-learns.md (40 episodes): after two collections every one of
    the 6 runs had gained +0.25 to +0.38 (flow-sde +0.25 / +0.25 / +0.33, flow-noise +0.38 / +0.35 / +0.28)."""
    from eqrl_offline.analysis.finetune import read_run, summarize_runs
    from eqrl_offline.finetune.io import run_to_folder
    from eqrl_offline.finetune.loop import FinetuneSpec, build_finetune_config

    sampler = REPO / "models" / "reach-wall-strict-v3-tiled"
    runs = []
    for method in ("flow-sde", "flow-noise"):
        for seed in (0, 1, 2):
            cfg = build_finetune_config(method, (10, 10), ["groups=4"], seed=seed)
            out = tmp_path / f"{method}-{seed}"
            run_to_folder(FinetuneSpec("reach-wall-strict-v3", str(sampler), cfg, env_steps=12_000,
                                       eval_every=12_000, eval_episodes=20), out)
            runs.append(read_run(out))
    summary = summarize_runs(runs)
    per_seed = {m: [(r["seed"], r["start"], r["final"]) for r in runs if r["method"] == m] for m in summary}
    assert len({r["start"] for r in runs}) == 1 and runs[0]["start"] <= 0.5, per_seed  # one start, failing often
    for m, s in summary.items():
        assert s["delta_mean"] >= 0.10 and s["improved"] >= 2, (m, s, per_seed)
