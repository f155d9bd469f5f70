"""Reliability through the CLI, by class: data safety, option validation, concurrency. Every refusal is exit 2 and one
line naming the file or option; nothing the user had is deleted or half-written."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import eqrl_offline
from eqrl_cli.main import app
from eqrl_offline.errors import EqrlError
from eqrl_offline.fsutil import clean_stale, publish

TINY = ["--set", "num_qs=2", "--set", "hidden=16", "--set", "warmup_queries=8", "--set", "batch=8", "--set", "k0=2",
        "--set", "k_min=1", "--set", "k_max=3", "--set", "c0=4", "--set", "c_min=2", "--set", "c_max=8",
        "--set", "log_every=5", "--set", "episodes_per_collection=4", "--set", "grad_steps_per_collection=5"]


def one_line_error(r, *needles):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def digest(folder: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        h.update(str(f.relative_to(folder)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def smp(store3, tmp_path_factory, tiny_flow_sampler):
    from eqrl_offline.data import Store

    return tiny_flow_sampler(tmp_path_factory.mktemp("relsmp") / "smp", horizon=12, hidden=16, store=Store(store3))


@pytest.fixture(scope="module")
def adaptor(store3, smp, tmp_path_factory):
    out = tmp_path_factory.mktemp("relad") / "ad"
    r = CliRunner().invoke(app, ["train-offline", str(store3), "--sampler", str(smp), "--steps", "10", "--out", str(out), *TINY])
    assert r.exit_code == 0, r.output
    return out


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


# ---- data safety --------------------------------------------------------------------------------------------------
def test_eval_out_never_deletes_an_existing_folder(store3, smp, tmp_path):
    victim = tmp_path / "victim"
    shutil.copytree(store3, victim)
    before = digest(victim)
    r = run("eval", "--sim", "metaworld:peg-insert-side", "--sampler", smp, "--method", "fixed:2,4", "--episodes", 1,
            "--max-steps", 5, "--out", victim)
    one_line_error(r, str(victim), "already exists", "--force")
    assert digest(victim) == before


def test_local_score_refuses_an_existing_out_before_any_work(store3, smp, tmp_path):
    out = tmp_path / "s.parquet"
    out.write_bytes(b"mine")
    one_line_error(run("score", store3, "--sampler", smp, "--out", out, "--k", "1", "--c", "4"), str(out), "--force")
    assert out.read_bytes() == b"mine"
    r = run("score", store3, "--sampler", smp, "--out", out, "--k", "1", "--c", "4", "--stride", 20, "--force")
    assert r.exit_code == 0, r.output
    assert out.read_bytes() != b"mine"


def test_unfinished_adaptor_is_refused_by_eval_unless_asked(store3, smp, tmp_path):
    from eqrl_offline.data import Store
    from eqrl_offline.eqrl.config import build_config
    from eqrl_offline.eqrl.train import new_run, train
    from eqrl_offline.sampler import load_sampler

    cfg = build_config("metaworld", overrides=[t for t in TINY if t != "--set"] + ["train_steps=40"])
    train(new_run(cfg, Store(store3), load_sampler(smp)), tmp_path / "part", stop_at=10)
    meta = json.loads((tmp_path / "part" / "config.json").read_text())
    assert meta["final"] is False and meta["step"] == 10
    args = ["eval", "--sim", "metaworld:peg-insert-side", "--sampler", smp, "--method", f"p={tmp_path / 'part'}",
            "--episodes", 1, "--max-steps", 5]
    one_line_error(run(*args, "--out", tmp_path / "ev"), "an unfinished run (step 10 of 40)", "--allow-partial")
    assert not (tmp_path / "ev").exists()
    r = run(*args, "--out", tmp_path / "ev", "--allow-partial")
    assert r.exit_code == 0, r.output


def test_resume_on_another_store_is_refused(store3, smp, adaptor, tmp_path, v30):
    other = tmp_path / "other"
    shutil.copytree(store3, other)
    m = json.loads((other / "manifest.json").read_text())
    m["source_fingerprint"] = "0" * 16
    (other / "manifest.json").write_text(json.dumps(m))
    r = run("train-offline", other, "--sampler", smp, "--steps", "10", "--out", adaptor, "--resume", *TINY)
    one_line_error(r, "trained on store", "fingerprint")


def test_resume_under_another_onemkl_branch_is_refused(store3, smp, adaptor, tmp_path):
    """Resume is exact only under the oneMKL branch the run started under (eqrl_offline/numerics.py)."""
    ad = tmp_path / "ad"
    shutil.copytree(adaptor, ad)
    cfg = json.loads((ad / "config.json").read_text())
    assert cfg["numerics"]["mkl_cbwr"] == os.environ["MKL_CBWR"]  # recorded (the suite runs --numerics reproducible)
    cfg["numerics"]["mkl_cbwr"] = "AUTO"
    (ad / "config.json").write_text(json.dumps(cfg))
    r = run("train-offline", store3, "--sampler", smp, "--steps", "10", "--out", ad, "--resume", *TINY)
    one_line_error(r, "was started under MKL_CBWR=AUTO", "resume with --numerics fast, with MKL_CBWR unset")


def test_killed_force_run_leaves_the_old_adaptor_whole(store3, smp, adaptor, tmp_path):
    """SIGKILL a `train-offline --force` over an adaptor after its first checkpoint: the old adaptor is untouched."""
    target = tmp_path / "ad"
    shutil.copytree(adaptor, target)
    before = digest(target)
    cmd = [str(Path(sys.executable).with_name("eqrl")), "train-offline", str(store3), "--sampler", str(smp), "--steps",
           "100000", "--out", str(target), "--force", *TINY, "--set", "checkpoint_every=5"]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env={**os.environ, "HF_HUB_OFFLINE": "1"})
    staging = tmp_path / f".ad.replacing.tmp-{p.pid}"
    t0 = time.time()
    while not (staging / "checkpoints").is_dir() and time.time() - t0 < 120:
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    assert (staging / "checkpoints").is_dir(), "the run never reached its first checkpoint"
    assert digest(target) == before


# ---- option validation --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("extra,needle", [
    (["--set", "batch=0"], "batch must be an integer >= 1"),
    (["--set", "episodes_per_collection=0"], "episodes_per_collection"),
    (["--set", "checkpoint_every=0"], "checkpoint_every"),
    (["--set", "target_entropy=abc"], "target_entropy='abc': expected auto or a number"),
    (["--set", "compile_update=maybe"], "compile_update 'maybe'; expected auto, on or off"),
    (["--steps", "0"], "--steps"),
    (["--steps", "-5"], "--steps"),
    (["--resume", "--force"], "--resume"),
])
def test_train_offline_refuses_nonsense_in_one_line(store3, smp, tmp_path, extra, needle):
    r = run("train-offline", store3, "--sampler", smp, "--out", tmp_path / "ad", *TINY, *extra)
    one_line_error(r, needle)
    assert not (tmp_path / "ad").exists()


@pytest.mark.parametrize("extra,needle", [
    (["--episodes", "0"], "--episodes"),
    (["--workers", "0"], "--workers"),
    (["--seeds", "a"], "--seeds"),
    (["--envs", "0"], "--envs"),
    (["--engine", "spark"], "--engine"),
    (["--method", "fixed:10,500"], "C = 500 exceeds the sampler's horizon H = 12"),
    (["--address", "127.0.0.1:1"], "--address"),
])
def test_eval_refuses_nonsense_in_one_line(smp, tmp_path, extra, needle):
    method = [] if any(e.startswith("fixed:") for e in extra) else ["--method", "fixed:2,4"]
    r = run("eval", "--sim", "metaworld:peg-insert-side", "--sampler", smp, "--out", tmp_path / "ev", *method, *extra)
    one_line_error(r, needle)
    assert not (tmp_path / "ev").exists()


def test_eval_refuses_a_sampler_of_another_action_size(tmp_path, tiny_flow_sampler):
    bad = tiny_flow_sampler(tmp_path / "bad", action_dim=3, horizon=8)
    r = run("eval", "--sim", "metaworld:peg-insert-side", "--sampler", bad, "--out", tmp_path / "ev", "--method", "fixed:2,4",
            "--episodes", 1)
    one_line_error(r, "action dim 3", "needs 4")


@pytest.mark.parametrize("extra,needle", [
    (["--hidden", "0"], "--hidden"), (["--batch", "0"], "--batch"), (["--device", "gpu"], "--device"),
    (["--latent-shape", "half"], "--latent-shape"), (["--predict", "noise"], "--predict"),
])
def test_train_base_refuses_nonsense(store3, tmp_path, extra, needle):
    one_line_error(run("train-base", store3, "--out", tmp_path / "b", "--steps", 5, *extra), needle)


def test_train_base_checks_out_before_training(store3, tmp_path):
    (tmp_path / "b").mkdir()
    t0 = time.perf_counter()
    one_line_error(run("train-base", store3, "--out", tmp_path / "b", "--steps", 100000), "already exists", "--force")
    assert time.perf_counter() - t0 < 60  # refused up front, not after 100k steps


def test_viz_episode_out_of_range_names_the_episode(store3, tmp_path):
    one_line_error(run("viz", "trajectory", store3, "--episode", 99, "--out", tmp_path / "x.rrd"), "--episode",
                   "episode 99 is not in", "0..2")


# ---- concurrency and stale files ----------------------------------------------------------------------------------
def test_two_writers_cannot_both_win(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "who").write_text("a")
    (b / "who").write_text("b")
    publish(a, tmp_path / "out", replace=False)
    with pytest.raises(EqrlError, match="already exists"):
        publish(b, tmp_path / "out", replace=False)
    assert (tmp_path / "out" / "who").read_text() == "a" and not b.exists()


def test_publish_with_replace_swaps_whole_folders(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old").write_text("1")
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "fresh").write_text("2")
    publish(tmp_path / "new", tmp_path / "out", replace=True)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["fresh"] and sorted(os.listdir(tmp_path)) == ["out"]


def test_stale_temporaries_of_dead_runs_are_cleaned(tmp_path):
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".store.tmp-{dead.pid}"
    stale.mkdir()
    live = tmp_path / f".store.tmp-{os.getpid()}"
    live.mkdir()
    other = tmp_path / ".unrelated.tmp-1"
    other.mkdir()
    assert clean_stale(tmp_path / "store") == [stale]
    assert not stale.exists() and live.exists() and other.exists()


# ---- corrupt artifacts of our own -----------------------------------------------------------------------------------
@pytest.mark.parametrize("verb", ["train-base", "score", "train-offline", "report-scores"])
def test_a_corrupt_store_table_is_one_line(store3, smp, tmp_path, verb):
    bad = tmp_path / "store"
    shutil.copytree(store3, bad)
    (bad / "frames.parquet").write_bytes((bad / "frames.parquet").read_bytes()[:200])
    args = {"train-base": ["train-base", bad, "--out", tmp_path / "b", "--steps", 5],
            "score": ["score", bad, "--sampler", smp, "--out", tmp_path / "s.parquet", "--k", 1, "--c", 4],
            "train-offline": ["train-offline", bad, "--sampler", smp, "--out", tmp_path / "ad", "--steps", 5, *TINY],
            "report-scores": ["report", "scores", tmp_path / "nope.parquet", "--store", bad]}[verb]
    one_line_error(run(*args), "frames.parquet", "corrupt or truncated")


@pytest.mark.parametrize("which,needle", [("model.safetensors", "corrupt or truncated safetensors"),
                                          ("normalization.safetensors", "corrupt or truncated safetensors"),
                                          ("config.json", "horizon is 'fifty'")])
def test_a_corrupt_sampler_is_one_line(store3, smp, tmp_path, which, needle):
    bad = tmp_path / "smp"
    shutil.copytree(smp, bad)
    if which == "config.json":
        cfg = json.loads((bad / which).read_text())
        cfg["horizon"] = "fifty"
        (bad / which).write_text(json.dumps(cfg))
    else:
        (bad / which).write_bytes(b"\x00" * 12)
    one_line_error(run("score", store3, "--sampler", bad, "--out", tmp_path / "s.parquet", "--k", 1, "--c", 4), which, needle)


def test_a_corrupt_adaptor_is_one_line(smp, adaptor, tmp_path):
    bad = tmp_path / "ad"
    shutil.copytree(adaptor, bad)
    (bad / "adaptor.safetensors").write_bytes(b"junk")
    r = run("eval", "--sim", "metaworld:peg-insert-side", "--sampler", smp, "--method", f"a={bad}", "--episodes", 1,
            "--max-steps", 5, "--out", tmp_path / "ev")
    one_line_error(r, "adaptor.safetensors", "corrupt or truncated")


@pytest.mark.parametrize("out", [".", "/proc/eqrl-test/out"])
def test_an_unwritable_out_is_refused_before_work(store3, smp, v30, tmp_path, out, monkeypatch):
    monkeypatch.chdir(tmp_path)
    needle = "refuses new files" if out.startswith("/proc") else "current or root folder, or holds it"
    one_line_error(run("score", store3, "--sampler", smp, "--out", out, "--k", 1, "--c", 4, "--force"), needle)
    one_line_error(run("ingest", v30, "--out", out, "--force"), needle)


# ---- SIGKILL mid-write ----------------------------------------------------------------------------------------------
def _kill_mid_write(cmd: list[str], out: Path, wait_for: str, timeout: float = 120.0) -> bool:
    """Start ``cmd``; SIGKILL it once ``wait_for`` is seen (a temporary sibling of ``out``, or 'run' for a fixed delay
    into the work). Returns whether it was killed before finishing."""
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    t0 = time.time()
    while p.poll() is None and time.time() - t0 < timeout:
        if wait_for == "tmp" and any(out.parent.glob(f".{out.name}.tmp-*")):
            break
        if wait_for == "run" and time.time() - t0 > 12:
            break
        time.sleep(0.01)
    killed = p.poll() is None
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=30)
    return killed


@pytest.mark.slow
@pytest.mark.parametrize("verb", ["ingest", "score", "eval"])
def test_sigkill_mid_write_leaves_the_old_artifact_whole(verb, store3, recorded3, smp, tmp_path):
    eqrl = str(Path(sys.executable).with_name("eqrl"))
    out = tmp_path / {"ingest": "store", "score": "s.parquet", "eval": "ev"}[verb]
    first = {"ingest": [eqrl, "ingest", str(recorded3), "--out", str(out)],
             "score": [eqrl, "score", str(store3), "--sampler", str(smp), "--out", str(out), "--k", "1", "--c", "4",
                       "--stride", "40"],
             "eval": [eqrl, "eval", "--sim", "metaworld:peg-insert-side", "--sampler", str(smp), "--method", "fixed:2,4",
                      "--episodes", "1", "--max-steps", "5", "--out", str(out)]}[verb]
    assert subprocess.run(first, capture_output=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}).returncode == 0
    before = digest(out) if out.is_dir() else hashlib.sha256(out.read_bytes()).hexdigest()
    if verb == "ingest":
        again = first
    elif verb == "score":
        again = [*first[:-2], "--stride", "1"]
    else:
        again = [*first[:first.index("--episodes")], "--episodes", "200", "--max-steps", "200", "--out", str(out)]
    killed = _kill_mid_write([*again, "--force"], out, "tmp" if verb != "eval" else "run")
    after = digest(out) if out.is_dir() else hashlib.sha256(out.read_bytes()).hexdigest()
    assert killed or verb == "ingest", f"{verb} finished before it could be killed"  # ingest of 3 episodes may win the race
    if killed:
        assert after == before, f"{verb}: the old artifact changed under a kill"
    leftovers = sorted(p.name for p in out.parent.glob(f".{out.name}.*"))
    # the next run cleans what the killed one left
    assert subprocess.run([*first, "--force"], capture_output=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}).returncode == 0
    assert not list(out.parent.glob(f".{out.name}.tmp-*")), leftovers


@pytest.mark.slow
def test_two_concurrent_ingests_to_one_out_exactly_one_wins(recorded3, tmp_path):
    eqrl = str(Path(sys.executable).with_name("eqrl"))
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    for trial in range(3):
        out = tmp_path / f"store{trial}"
        procs = [subprocess.Popen([eqrl, "ingest", str(recorded3), "--out", str(out)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
        codes = sorted(p.wait(timeout=120) for p in procs)
        assert codes == [0, 2], codes
        assert json.loads((out / "manifest.json").read_text())["episodes"] == 3
        assert not list(tmp_path.glob(f".store{trial}.*"))


def test_a_kill_between_the_fallback_renames_gives_the_old_artifact_back(tmp_path):
    """Where renameat2 is missing, publish moves the old artifact aside first; if a kill falls between the two renames,
    the next run puts it back instead of removing it."""
    dead = subprocess.Popen(["true"])
    dead.wait()
    old = tmp_path / f".store.old-{dead.pid}"
    old.mkdir()
    (old / "keep").write_text("mine")
    (tmp_path / f".store.tmp-{dead.pid}").mkdir()
    clean_stale(tmp_path / "store")
    assert (tmp_path / "store" / "keep").read_text() == "mine" and sorted(os.listdir(tmp_path)) == ["store"]


def test_force_onto_a_file_where_a_folder_goes_is_refused_before_work(store3, smp, tmp_path):
    (tmp_path / "ev").write_text("a file")
    r = run("eval", "--sim", "metaworld:peg-insert-side", "--sampler", smp, "--method", "fixed:2,4", "--episodes", 1,
            "--max-steps", 5, "--out", tmp_path / "ev", "--force")
    assert r.exit_code == 2, r.output
    assert (tmp_path / "ev").read_text() == "a file"


def test_a_writer_that_loses_the_race_keeps_its_result(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        (d / "who").write_text(d.name)
    publish(a, tmp_path / "out", replace=False)
    with pytest.raises(EqrlError, match="this run's result is kept at"):
        publish(b, tmp_path / "out", replace=False)
    kept = next(tmp_path.glob("out.rejected-*"))
    assert (kept / "who").read_text() == "b" and (tmp_path / "out" / "who").read_text() == "a"


# ---- numbers that repeat on other CPUs ------------------------------------------------------------------------------
def _train_in_a_fresh_process(store3, smp, out, env_extra, *sets):
    env = {k: v for k, v in os.environ.items() if k not in ("MKL_CBWR", "EQRL_NUMERICS")} | env_extra
    eqrl = str(Path(sys.executable).with_name("eqrl"))
    subprocess.run([eqrl, "train-offline", str(store3), "--sampler", str(smp), "--steps", "40", "--out", str(out),
                    "--set", "warmup_queries=8", "--set", "batch=64", "--set", "log_every=20", *sets],
                   env=env, check=True, capture_output=True)
    return hashlib.sha256((out / "adaptor.safetensors").read_bytes()).hexdigest(), json.loads((out / "config.json").read_text())


@pytest.mark.slow
def test_numerics_are_fast_by_default_and_reproducible_on_request(store3, smp, tmp_path):
    """oneMKL picks its kernels per CPU, and that choice alone changes a training run's weights between two machines
    (eqrl_offline/numerics.py). By default the package leaves it alone (the CPU's own kernels); --numerics
    reproducible and EQRL_NUMERICS=reproducible both pin the COMPATIBLE branch and train exactly as
    MKL_CBWR=COMPATIBLE does; the adaptor records the settings it ran under."""
    import torch

    fast, cfg = _train_in_a_fresh_process(store3, smp, tmp_path / "a", {})
    assert cfg["numerics"]["mkl_cbwr"] == "AUTO" and cfg["numerics"]["mode"] == "fast"
    assert cfg["numerics"]["torch"] == torch.__version__
    flag, cfg_flag = _train_in_a_fresh_process(store3, smp, tmp_path / "b", {}, "--numerics", "reproducible")
    env, _ = _train_in_a_fresh_process(store3, smp, tmp_path / "c", {"EQRL_NUMERICS": "reproducible"})
    explicit, _ = _train_in_a_fresh_process(store3, smp, tmp_path / "d", {"MKL_CBWR": "COMPATIBLE"})
    assert flag == env == explicit
    assert cfg_flag["numerics"]["mkl_cbwr"] == "COMPATIBLE" and cfg_flag["numerics"]["mode"] == "reproducible"
    if torch.backends.cpu.get_cpu_capability() in ("AVX2", "AVX512"):  # the CPU's own kernels: other weights
        assert fast != flag


def test_importing_the_package_leaves_onemkl_alone_unless_asked():
    code = "import os, eqrl_offline; print(os.environ.get('MKL_CBWR', '-'))"
    base = {k: v for k, v in os.environ.items() if k not in ("MKL_CBWR", "EQRL_NUMERICS")}
    got = {mode: subprocess.run([sys.executable, "-c", code], env={**base, **extra}, check=True, capture_output=True,
                                text=True).stdout.strip()
           for mode, extra in (("default", {}), ("reproducible", {"EQRL_NUMERICS": "reproducible"}),
                               ("user", {"EQRL_NUMERICS": "reproducible", "MKL_CBWR": "AVX2"}))}
    assert got == {"default": "-", "reproducible": "COMPATIBLE", "user": "AVX2"}


def test_numerics_mode_for_a_run_respects_the_users_mkl_cbwr_and_restores_the_environment(monkeypatch):
    """The flag forces the pin; EQRL_NUMERICS alone lets an MKL_CBWR the user exported win; --numerics fast undoes
    only a pin made by the package; the environment is as it was after the run."""
    import eqrl_offline.numerics as nm

    monkeypatch.setattr(nm, "_PINNED_BY_US", False)
    monkeypatch.setenv("EQRL_NUMERICS", "reproducible")
    monkeypatch.setenv("MKL_CBWR", "AVX2")
    with nm.numerics_mode(None):
        assert os.environ["MKL_CBWR"] == "AVX2"  # the user's choice wins over the environment's mode
    with nm.numerics_mode("reproducible"):
        assert os.environ["MKL_CBWR"] == "COMPATIBLE"  # the flag is explicit
    assert os.environ["MKL_CBWR"] == "AVX2" and os.environ["EQRL_NUMERICS"] == "reproducible"
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")  # exported by the user, not by the package
    with nm.numerics_mode("fast"):
        assert os.environ["MKL_CBWR"] == "COMPATIBLE" and "EQRL_NUMERICS" not in os.environ
    monkeypatch.delenv("MKL_CBWR")
    nm.apply_from_env()  # the import's pin
    with nm.numerics_mode("fast"):
        assert "MKL_CBWR" not in os.environ
    assert os.environ["MKL_CBWR"] == "COMPATIBLE"


def test_an_unknown_numerics_mode_is_refused_in_one_line(store3, smp, tmp_path, monkeypatch):
    one_line_error(run("train-offline", store3, "--sampler", smp, "--out", tmp_path / "x", "--numerics", "exact"),
                   "--numerics", "'exact'", "fast, reproducible")
    monkeypatch.setenv("EQRL_NUMERICS", "bits")
    one_line_error(run("train-offline", store3, "--sampler", smp, "--out", tmp_path / "x"), "EQRL_NUMERICS", "'bits'")
    assert not (tmp_path / "x").exists()


_MLP_STEPS = """import hashlib, sys, torch
import eqrl_offline  # noqa: F401
torch.set_num_threads(int(sys.argv[1]))
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(64, 256), torch.nn.SiLU(), torch.nn.Linear(256, 256), torch.nn.SiLU(),
                          torch.nn.Linear(256, 1))
opt = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
x, y = torch.randn(512, 64), torch.randn(512, 1)
for _ in range(10):
    loss = ((net(x) - y) ** 2).mean(); opt.zero_grad(); loss.backward(); opt.step()
print(hashlib.sha256(b"".join(p.detach().numpy().tobytes() for p in net.parameters())).hexdigest(),
      eqrl_offline.numerics.numerics()["mkl_cbwr"], torch.get_num_threads())
"""


def test_under_the_pin_the_thread_count_does_not_change_the_matrix_products():
    """Under COMPATIBLE, oneMKL's products do not depend on the thread count (under AVX2 the same snippet gave other
    weights at each of 1, 2 and 8 threads here). Other kernels may (ATen's reductions), so train-offline and the eval
    workers still run 1 thread on every machine."""
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"} | {"EQRL_NUMERICS": "reproducible"}
    runs = {t: subprocess.run([sys.executable, "-c", _MLP_STEPS, str(t)], env=env, check=True, capture_output=True,
                              text=True).stdout.split() for t in (1, 2, 8)}
    assert [(branch, int(threads)) for _, branch, threads in runs.values()] == [("COMPATIBLE", t) for t in (1, 2, 8)]
    assert len(runs[1][0]) == 64 and runs[1][0] == runs[2][0] == runs[8][0]


def test_every_optimizer_of_the_package_is_fused():
    """Torch's default Adam on the CPU takes its sqrt from oneMKL's vector math, whose bits differ between CPUs even
    under the pin; the fused kernel computes it exactly (eqrl_offline/numerics.py). Only the kept reference update
    (experiments/reference_update.py, timed and tested against the live one) and the benches may use the default."""
    import ast

    kept = {Path(eqrl_offline.__file__).parent / "experiments" / n for n in ("reference_update.py", "bench.py")}
    roots = [Path(eqrl_offline.__file__).parent, Path(eqrl_offline.__file__).parents[1] / "eqrl_cli"]
    unfused = []
    for path in (p for root in roots for p in root.rglob("*.py") if p not in kept):
        for node in ast.walk(ast.parse(path.read_text())):
            name = getattr(node.func, "attr", getattr(node.func, "id", None)) if isinstance(node, ast.Call) else None
            if name in ("Adam", "AdamW"):
                if not any(k.arg == "fused" and getattr(k.value, "value", None) is True for k in node.keywords):
                    unfused.append(f"{path.name}:{node.lineno}")
            elif name in ("RMSprop", "Adagrad", "Adadelta", "Adamax", "NAdam", "RAdam"):  # sqrt through vector math
                unfused.append(f"{path.name}:{node.lineno} ({name})")
    assert not unfused, unfused


def test_train_base_predict_data_writes_a_sampler_that_says_so(store3, tmp_path):
    r = run("train-base", store3, "--out", tmp_path / "b", "--steps", 2, "--hidden", 16, "--layers", 1, "--horizon", 4,
            "--predict", "data")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "b" / "config.json").read_text())["predict"] == "data"
    from eqrl_offline.sampler import load_sampler

    s = load_sampler(tmp_path / "b")
    rng = np.random.default_rng(0)
    chunk = s.sample(rng.normal(size=(2, s.obs_dim)).astype(np.float32), s.gaussian_latent(rng, 2), 3)
    assert chunk.shape == (2, 4, s.action_dim) and np.isfinite(chunk).all()
