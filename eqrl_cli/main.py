"""The ``eqrl`` Typer app: one module per verb."""

from __future__ import annotations

import typer

from .common import OneLineErrors
from .eval import eval_cmd
from .finetune import finetune_cmd
from .ingest import ingest_cmd
from .recommend import recommend_cmd
from .record import record_cmd
from .report import report_app
from .score import score_cmd
from .sensitivity import sensitivity_cmd
from .train_base import train_base_cmd
from .train_classifier import train_classifier_cmd
from .train_offline import train_offline_cmd
from .train_online import train_online_cmd
from .viz import viz_app

app = typer.Typer(cls=OneLineErrors, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="EQRL offline: score, steer and schedule frozen flow-matching action policies.")
app.command("record")(record_cmd)
app.command("ingest")(ingest_cmd)
app.command("train-base")(train_base_cmd)
app.command("eval")(eval_cmd)
app.command("score")(score_cmd)
app.command("train-offline")(train_offline_cmd)
app.command("train-online")(train_online_cmd)
app.command("finetune")(finetune_cmd)
app.command("train-classifier")(train_classifier_cmd)
app.command("recommend")(recommend_cmd)
app.command("sensitivity")(sensitivity_cmd)
app.add_typer(viz_app, name="viz")
app.add_typer(report_app, name="report")

if __name__ == "__main__":
    app()
