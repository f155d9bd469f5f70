"""Environment faults, each made real (a full tmpfs, a file-size limit, a user without write permission, a read-only
mount, a file removed mid-read, SIGTERM and SIGINT): one line naming the operation and the path, exit 3 (130 / 143
for the signals), nothing half-written, the old artifact whole."""

from __future__ import annotations

import hashlib
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from eqrl_cli.main import app

FIX = Path(__file__).parent / "fixtures" / "lerobot_diffusion_envstate"
POLICY = FIX / "pretrained_model"
EQRL = [sys.executable, "-m", "eqrl_cli.main"]
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONUNBUFFERED": "1"}


def digest(p: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(q for q in ([p] if p.is_file() else p.rglob("*")) if q.is_file()):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name or ".replacing" in p.name)


def error_line(output: str, *needles: str) -> str:
    lines = [x for x in output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def store(envstate_store):
    return envstate_store


@pytest.fixture
def mount(tmp_path):
    """``mount(size_kb, ro=False)``: a real tmpfs under tmp_path (unmounted afterwards); skipped where mount is not
    allowed (the file-size-limit test below makes the same fault without it)."""
    made = []

    def make(size_kb: int) -> Path:
        point = tmp_path / f"fs{len(made)}"
        point.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs", str(point)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()})")
        made.append(point)
        return point

    yield make
    for p in made:
        subprocess.run(["umount", "-l", str(p)], capture_output=True)


def fill(fs: Path) -> None:
    """Fill the file system to its last block."""
    fd = os.open(fs / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


def test_a_full_disk_is_one_line_and_the_old_artifacts_stay_whole(store, mount):
    fs = mount(512)
    old_store, old_scores = fs / "store", fs / "s.parquet"
    shutil.copytree(store, old_store)
    r = CliRunner().invoke(app, ["score", str(store), "--sampler", str(POLICY), "--out", str(old_scores), "--k", "2",
                                 "--c", "2"])
    assert r.exit_code == 0, r.output
    before = digest(old_store), digest(old_scores)
    fill(fs)
    r = CliRunner().invoke(app, ["ingest", str(FIX / "dataset"), "--out", str(old_store), "--force"])
    assert r.exit_code == 3
    error_line(r.output, str(old_store), "writing failed: No space left on device", "free space")
    r = CliRunner().invoke(app, ["score", str(store), "--sampler", str(POLICY), "--out", str(old_scores), "--k", "2",
                                 "--c", "2", "--force"])
    assert r.exit_code == 3
    error_line(r.output, str(old_scores), "No space left on device")
    assert (digest(old_store), digest(old_scores)) == before and leftovers(fs) == []


def test_a_file_size_limit_is_one_line_and_leaves_nothing(store, tmp_path):
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write then fails with EFBIG instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))

    out = tmp_path / "store"
    r = subprocess.run([*EQRL, "ingest", str(FIX / "dataset"), "--out", str(out)], env=ENV, capture_output=True,
                       text=True, preexec_fn=limit, timeout=300)
    assert r.returncode == 3, r.stderr
    error_line(r.stderr, str(out), "File too large", "ulimit -f")
    assert not out.exists() and leftovers(tmp_path) == []


def as_unprivileged(cmd: list[str]) -> list[str]:
    """``cmd`` without the power to ignore file modes: as root, through setpriv with the DAC capabilities dropped."""
    if os.geteuid() != 0:
        return cmd
    if shutil.which("setpriv") is None:
        pytest.skip("root without setpriv cannot be denied a write by a file mode")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--", *cmd]


def test_permission_denied_on_out_or_its_parent_is_refused_before_work(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    for out in (locked / "store", locked / "deeper" / "store"):
        r = subprocess.run(as_unprivileged([*EQRL, "ingest", str(FIX / "dataset"), "--out", str(out)]), env=ENV,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 3, r.stderr
        error_line(r.stderr, str(out), "Permission denied", "from --out")
    assert list(locked.iterdir()) == []


def test_a_read_only_dataset_ingests_and_a_read_only_out_is_one_line(tmp_path, mount):
    fs = mount(2048)
    shutil.copytree(FIX / "dataset", fs / "dataset")
    before = digest(fs / "dataset")
    r = subprocess.run(["mount", "-o", "remount,ro", str(fs)], capture_output=True)
    assert r.returncode == 0, r.stderr
    r = CliRunner().invoke(app, ["ingest", str(fs / "dataset"), "--out", str(tmp_path / "store")])
    assert r.exit_code == 0, r.output  # reading needs no write access to the dataset
    assert digest(fs / "dataset") == before
    r = CliRunner().invoke(app, ["ingest", str(fs / "dataset"), "--out", str(fs / "store")])
    assert r.exit_code == 3
    error_line(r.output, str(fs / "store"), "Read-only file system")


def test_a_file_removed_mid_read_is_one_line(tmp_path, monkeypatch):
    """The data file is listed, then really removed before it is read."""
    from eqrl_offline.data import lerobot_io

    ds = tmp_path / "ds"
    shutil.copytree(FIX / "dataset", ds)
    listed = lerobot_io.list_data_files

    def list_then_remove(root, version):
        files = listed(root, version)
        files[0].unlink()
        return files

    monkeypatch.setattr(lerobot_io, "list_data_files", list_then_remove)
    r = CliRunner().invoke(app, ["ingest", str(ds), "--out", str(tmp_path / "store")])
    assert r.exit_code == 3, r.output
    error_line(r.output, "file-000.parquet", "reading failed", "removed or moved")
    assert not (tmp_path / "store").exists() and leftovers(tmp_path) == []


@pytest.fixture(scope="module")
def trained(envstate_store, tmp_path_factory) -> Path:
    """A 5-step adaptor of the DDIM policy: the artifact a signalled --force run must leave whole."""
    out = tmp_path_factory.mktemp("trained") / "ad"
    r = subprocess.run([*EQRL, "train-offline", str(envstate_store), "--sampler", str(POLICY), "--out", str(out),
                        "--steps", "5", "--set", "checkpoint_every=5", "--set", "episodes_per_collection=2"], env=ENV,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.parametrize("sig,code,word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_a_signal_mid_run_removes_the_temporary_and_keeps_the_old_adaptor(store, trained, tmp_path, sig, code, word):
    out = tmp_path / "ad"
    shutil.copytree(trained, out)
    before = digest(out)
    p = subprocess.Popen([*EQRL, "train-offline", str(store), "--sampler", str(POLICY), "--out", str(out), "--set",
                          "checkpoint_every=5", "--set", "episodes_per_collection=2", "--steps", "100000", "--force"],
                         env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not leftovers(tmp_path) and time.time() - t0 < 300 and p.poll() is None:
        time.sleep(0.2)
    assert leftovers(tmp_path), "the run never started its temporary folder"
    time.sleep(1.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    assert p.returncode == code, err
    assert [x for x in err.strip().splitlines() if x.strip()][-1].strip() == word, err
    assert "Traceback" not in err
    assert digest(out) == before and leftovers(tmp_path) == []


def test_a_signal_held_during_publish_is_delivered_after_it_and_leaves_no_temporary(tmp_path, monkeypatch):
    """SIGINT arriving inside publish waits for the rename (the artifact is whole), then interrupts; one arriving
    while the block writes leaves no temporary either."""
    from eqrl_offline import fsutil

    out = tmp_path / "a.json"
    real = fsutil._publish

    def interrupted(*args):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # held: delivered only once publish is done
        real(*args)

    monkeypatch.setattr(fsutil, "_publish", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fsutil.write_json_atomic(out, {"x": 1})
    assert out.read_text().strip().endswith("}") and leftovers(tmp_path) == []
    monkeypatch.setattr(fsutil, "_publish", real)
    with pytest.raises(KeyboardInterrupt):
        with fsutil.atomic_file(tmp_path / "b.json") as tmp:
            tmp.write_text("half")
            with fsutil.signals_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                raise ValueError("the block fails while a signal is held")
    assert not (tmp_path / "b.json").exists() and leftovers(tmp_path) == []
