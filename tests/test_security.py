"""A policy folder is data, not code: every vector a poisoned copy of the shipped DDIM folder could use is refused in
one line before anything of it runs, by every verb that loads a sampler; ``--trust-remote-code`` is the only way past
a step that names code (docs/SECURITY.md)."""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "models" / "reach-wall-strict-v3-ddim"
FIX = Path(__file__).parent / "fixtures" / "lerobot_diffusion_envstate"
PRE = "policy_preprocessor.json"


@pytest.fixture
def store(envstate_store):
    return envstate_store


def poisoned(tmp_path: Path, edit) -> Path:
    """A copy of the shipped folder with ``edit(folder, preprocessor steps)`` applied."""
    folder = tmp_path / "poisoned"
    shutil.copytree(POLICY, folder)
    doc = json.loads((folder / PRE).read_text())
    edit(folder, doc["steps"])
    (folder / PRE).write_text(json.dumps(doc))
    return folder


def popen_step(canary: Path) -> dict:
    return {"class": "subprocess.Popen", "config": {"args": ["touch", str(canary)]}}


def verb_args(verb: str, folder: Path, store: Path, tmp_path: Path) -> list[str]:
    out = tmp_path / f"out-{verb}"
    return {
        "score": ["score", str(store), "--sampler", str(folder), "--out", str(out), "--k", "2", "--c", "2"],
        "train-offline": ["train-offline", str(store), "--sampler", str(folder), "--out", str(out), "--steps", "2"],
        "eval": ["eval", "--sim", "metaworld:reach-wall-strict-v3", "--sampler", str(folder), "--method", "base",
                 "--episodes", "1", "--out", str(out)],
        "viz": ["viz", "trajectory", str(store), "--episode", "0", "--adaptor", str(tmp_path), "--sampler", str(folder),
                "--out", str(tmp_path / "t.rrd")],
        "sensitivity": ["sensitivity", "--sim", "metaworld:reach-wall-strict-v3", "--sampler", str(folder),
                        "--episodes", "1", "--report-dir", str(out)],
    }[verb]


def one_line(r, *needles: str) -> str:
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], r.output
    return lines[0]


@pytest.mark.parametrize("verb", ["score", "train-offline", "eval", "viz", "sensitivity"])
def test_a_step_that_names_code_is_refused_before_it_runs_by_every_verb(verb, store, tmp_path):
    canary = tmp_path / "CANARY"
    folder = poisoned(tmp_path, lambda f, steps: steps.append(popen_step(canary)))
    r = CliRunner().invoke(app, verb_args(verb, folder, store, tmp_path))
    assert r.exit_code == 2, r.output
    one_line(r, "policy_preprocessor.json", "step 4 (subprocess.Popen)", "--trust-remote-code")
    time.sleep(0.2)
    assert not canary.exists()
    assert not (tmp_path / f"out-{verb}").exists() and not (tmp_path / "t.rrd").exists()


def test_trust_remote_code_is_the_only_way_past_and_then_lerobot_runs_the_step(store, tmp_path):
    """With the flag, LeRobot's loader imports and calls the class (the canary appears), then refuses its type."""
    canary = tmp_path / "CANARY"
    folder = poisoned(tmp_path, lambda f, steps: steps.append(popen_step(canary)))
    r = CliRunner().invoke(app, [*verb_args("score", folder, store, tmp_path), "--trust-remote-code"])
    assert r.exit_code == 2 and "must inherit from ProcessorStep" in r.output, r.output
    for _ in range(50):
        if canary.exists():
            break
        time.sleep(0.1)
    assert canary.exists()
    import os

    assert "EQRL_TRUST_REMOTE_CODE" not in os.environ  # the flag is for that run only


def test_a_class_from_a_module_of_the_folder_is_never_imported(store, tmp_path, monkeypatch):
    """A module placed where Python would find it (``sys.path``), named by a step: not imported."""
    mods = tmp_path / "mods"
    mods.mkdir()
    (mods / "eqrl_canary_mod.py").write_text(f"open({str(tmp_path / 'IMPORTED')!r}, 'w').close()\nclass Step: pass\n")
    monkeypatch.syspath_prepend(str(mods))
    folder = poisoned(tmp_path, lambda f, steps: steps.insert(0, {"class": "eqrl_canary_mod.Step", "config": {}}))
    r = CliRunner().invoke(app, verb_args("score", folder, store, tmp_path))
    assert r.exit_code == 2
    one_line(r, "step 0 (eqrl_canary_mod.Step)")
    assert "eqrl_canary_mod" not in sys.modules and not (tmp_path / "IMPORTED").exists()


def _state_file(value):
    def edit(folder, steps):
        steps[3]["state_file"] = value
    return edit


def _symlinked_state(folder, steps):
    outside = folder.parent / "outside.safetensors"
    shutil.copy(folder / steps[3]["state_file"], outside)
    (folder / steps[3]["state_file"]).unlink()
    (folder / steps[3]["state_file"]).symlink_to(outside)


def _unregistered(folder, steps):
    steps[1]["registry_name"] = "not_a_registered_step"


def _remote_tokenizer_flag(folder, steps):
    steps.append({"registry_name": "tokenizer_processor", "config": {"tokenizer_name": "x", "trust_remote_code": True}})


def _tokenizer_with_code(folder, steps):
    tok = folder.parent / "tok"
    tok.mkdir()
    (tok / "tokenization_evil.py").write_text("raise SystemExit('ran')\n")
    (tok / "tokenizer_config.json").write_text(json.dumps({"auto_map": {"AutoTokenizer": ["tokenization_evil.Tok", None]}}))
    steps.append({"registry_name": "tokenizer_processor", "config": {"tokenizer_name": str(tok)}})


def _reward_classifier(folder, steps):
    """Registered by LeRobot, but no policy's processor: it loads a classifier (remote code on) from a hub id."""
    steps.append({"registry_name": "reward_classifier_processor", "config": {"pretrained_path": "attacker/clf"}})


def _registry_name_not_a_string(folder, steps):
    steps[1]["registry_name"] = ["to_batch_processor"]


def _state_file_loop(folder, steps):
    (folder / "loop").symlink_to("loop")
    steps[3]["state_file"] = "loop"


@pytest.mark.parametrize("edit,needle", [
    (_state_file("../policy_preprocessor_step_3_normalizer_processor.safetensors"), "points outside the policy folder"),
    (_state_file("/etc/passwd"), "points outside the policy folder"),
    (_symlinked_state, "is a link to"),
    (_unregistered, "not a processor step LeRobot registers"),
    (_remote_tokenizer_flag, "turns trust_remote_code on"),
    (_tokenizer_with_code, "brings its own code (tokenization_evil.py"),
    (_reward_classifier, "is not a step of LeRobot's pi0 / pi05 / SmolVLA / diffusion processors"),
    (_registry_name_not_a_string, "is not a processor step LeRobot registers"),
    (_state_file_loop, "cannot be resolved"),
])
def test_every_other_vector_of_a_processor_file_is_refused_in_one_line(store, tmp_path, edit, needle):
    folder = poisoned(tmp_path, edit)
    r = CliRunner().invoke(app, verb_args("score", folder, store, tmp_path))
    assert r.exit_code == 2, r.output
    one_line(r, "policy_preprocessor.json", needle)
    assert not (tmp_path / "out-score").exists()


@pytest.mark.parametrize("kind,needle", [("act", "has no adapter"), ("os.system", "is not one LeRobot registers"),
                                         (7, "is not one LeRobot registers")])
def test_a_config_type_lerobot_does_not_register_or_we_do_not_adapt_is_refused(store, tmp_path, kind, needle):
    folder = poisoned(tmp_path, lambda f, steps: None)
    cfg = json.loads((folder / "config.json").read_text())
    cfg["type"] = kind
    (folder / "config.json").write_text(json.dumps(cfg))
    r = CliRunner().invoke(app, verb_args("score", folder, store, tmp_path))
    assert r.exit_code == 2
    one_line(r, "config.json", needle)


def test_a_vlm_folder_with_its_own_code_is_refused(store, tmp_path):
    folder = poisoned(tmp_path, lambda f, steps: None)
    vlm = tmp_path / "vlm"
    vlm.mkdir()
    (vlm / "config.json").write_text(json.dumps({"auto_map": {"AutoConfig": "configuration_evil.Cfg"}}))
    cfg = json.loads((folder / "config.json").read_text())
    cfg["vlm_model_name"] = str(vlm)
    (folder / "config.json").write_text(json.dumps(cfg))
    r = CliRunner().invoke(app, verb_args("score", folder, store, tmp_path))
    assert r.exit_code == 2
    one_line(r, "config.json", "vlm_model_name", "brings its own code (config.json: auto_map)")


def test_a_config_linked_from_outside_is_refused(store, tmp_path):
    folder = poisoned(tmp_path, lambda f, steps: None)
    outside = tmp_path / "cfg.json"
    shutil.move(folder / "config.json", outside)
    (folder / "config.json").symlink_to(outside)
    r = CliRunner().invoke(app, verb_args("score", folder, store, tmp_path))
    assert r.exit_code == 2
    one_line(r, "config.json", "is a link to")


def test_the_shipped_folder_passes_and_every_step_it_has_is_a_policy_step():
    from eqrl_offline.sampler.policy_folder import POLICY_STEPS, check_policy_folder

    assert check_policy_folder(POLICY, with_processors=True) == "diffusion"
    for name in ("policy_preprocessor.json", "policy_postprocessor.json"):
        assert {st["registry_name"] for st in json.loads((POLICY / name).read_text())["steps"]} <= POLICY_STEPS


def test_a_folder_whose_postprocessor_has_no_device_step_loads(tmp_path):
    """Each pipeline gets the overrides of its own steps (LeRobot refuses one for a step it lacks)."""
    from eqrl_offline.sampler import load_sampler
    from eqrl_offline.sampler.policy_folder import step_overrides

    folder = poisoned(tmp_path, lambda f, steps: None)
    post = json.loads((folder / "policy_postprocessor.json").read_text())
    post["steps"] = [st for st in post["steps"] if st["registry_name"] != "device_processor"]
    (folder / "policy_postprocessor.json").write_text(json.dumps(post))
    assert step_overrides(folder, "policy_postprocessor.json", "cpu") == {}
    assert step_overrides(folder, PRE, "cpu") == {"device_processor": {"device": "cpu"}}
    assert load_sampler(folder).action_dim == 4


def test_nothing_is_downloaded_while_a_folder_loads_whatever_hf_hub_offline_says(monkeypatch):
    import huggingface_hub.constants as hub

    from eqrl_offline.sampler.policy_folder import hub_offline

    monkeypatch.setenv("HF_HUB_OFFLINE", "0")
    monkeypatch.setattr(hub, "HF_HUB_OFFLINE", False)
    with hub_offline():
        import os

        assert hub.HF_HUB_OFFLINE is True and os.environ["HF_HUB_OFFLINE"] == "1"
    assert hub.HF_HUB_OFFLINE is False and os.environ["HF_HUB_OFFLINE"] == "0"


def test_a_hub_cache_snapshot_of_a_policy_loads_and_its_blobs_count_as_inside(tmp_path):
    """``models--A--B/snapshots/REV`` with every file a link into ``../../blobs``, as huggingface_hub caches it."""
    from eqrl_offline.sampler import load_sampler

    repo = tmp_path / "models--local--ddim"
    snap = repo / "snapshots" / "rev1"
    shutil.copytree(POLICY, snap)
    (repo / "blobs").mkdir()
    for i, f in enumerate(sorted(snap.iterdir())):
        shutil.move(f, repo / "blobs" / f"b{i}")
        f.symlink_to(Path("../../blobs") / f"b{i}")
    assert load_sampler(snap).action_dim == 4
    state = next(snap.glob("policy_preprocessor_step_*.safetensors"))
    outside = tmp_path / "x.safetensors"
    shutil.copy(state.resolve(), outside)
    state.unlink()
    state.symlink_to(outside)
    from eqrl_offline.errors import EqrlError

    with pytest.raises(EqrlError, match="outside the policy folder"):
        load_sampler(snap)
