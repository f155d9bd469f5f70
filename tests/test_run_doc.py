"""scripts/run_doc.sh runs a page's ```bash blocks as written, and nothing else of it."""

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def run(page: Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(REPO / "scripts" / "run_doc.sh"), page.name], cwd=cwd, capture_output=True,
                          text=True)


def test_only_the_bash_blocks_run_in_order_from_the_repository_root(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# t\n```bash\nX=1; echo one $X\n```  \necho prose is not run\n```python\nprint('no')\n```\n"
                    "```bash\r\necho two $X; pwd\n```\r\n")
    r = run(page, tmp_path)  # a path relative to the caller's folder
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:3] == ["one 1", "two 1", str(REPO)]


def test_a_failing_command_an_open_block_or_no_page_is_an_error(tmp_path):
    (tmp_path / "fail.md").write_text("```bash\nfalse\necho not reached\n```\n")
    r = run(tmp_path / "fail.md", tmp_path)
    assert r.returncode != 0 and "not reached" not in r.stdout
    (tmp_path / "open.md").write_text("```bash\necho x\n")
    r = run(tmp_path / "open.md", tmp_path)
    assert r.returncode == 2 and "is not closed" in r.stderr and "x" not in r.stdout
    (tmp_path / "none.md").write_text("no blocks\n")
    assert run(tmp_path / "none.md", tmp_path).returncode == 2
    r = run(tmp_path / "missing.md", tmp_path)
    assert r.returncode == 2 and "expected a Markdown file" in r.stderr
