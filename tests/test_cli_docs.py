"""docs/cli.md is the CLI as the typer app defines it: regenerate with `make docs`."""

from __future__ import annotations

from eqrl_cli.docs import DOCS, cli_markdown


def test_the_cli_reference_is_up_to_date():
    text = cli_markdown()
    assert DOCS.read_text() == text, "docs/cli.md is out of date: run `make docs`"
    for verb in ("record", "ingest", "score", "train-offline", "train-online", "eval", "report headroom", "viz trajectory"):
        assert f"## `eqrl {verb}`" in text
