"""`ldvrl-bench`: one Typer sub-app per command group; each command's docstring is its help."""

from __future__ import annotations

from collections.abc import Callable

import typer

from ldvrl_bench.cli.ablation import ablation_app
from ldvrl_bench.cli.agent import agent_app, average, ensemble, mirror_symmetrise
from ldvrl_bench.cli.bench import bench_app
from ldvrl_bench.cli.dataset import dataset_app
from ldvrl_bench.cli.detect import detect
from ldvrl_bench.cli.detector import detector_app
from ldvrl_bench.cli.detector_eval import eval_detector
from ldvrl_bench.cli.detector_train import darknet_detector, ship_detector, train_detector
from ldvrl_bench.cli.env import env_app
from ldvrl_bench.cli.evaluate import evaluate
from ldvrl_bench.cli.export import export, ship_agent
from ldvrl_bench.cli.models import models
from ldvrl_bench.cli.plot import plot
from ldvrl_bench.cli.reproduce import reproduce
from ldvrl_bench.cli.sim import sim_app
from ldvrl_bench.cli.study import study_app
from ldvrl_bench.cli.suite import suite_app
from ldvrl_bench.cli.train import train
from ldvrl_bench.cli.weights import weights_app
from ldvrl_runtime.cli_errors import OneLineErrorsGroup

app = typer.Typer(cls=OneLineErrorsGroup, add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="ldvrl-bench: UAV dynamic object tracking with lightweight deep vision RL.")
app.add_typer(env_app, name="env")
app.add_typer(bench_app, name="bench")
app.add_typer(agent_app, name="agent")
app.add_typer(detector_app, name="detector")
app.add_typer(weights_app, name="weights")
app.add_typer(dataset_app, name="dataset")
app.add_typer(ablation_app, name="ablation")
app.add_typer(suite_app, name="suite")
app.add_typer(study_app, name="study")
app.add_typer(sim_app, name="sim")
app.command("train")(train)
app.command("evaluate")(evaluate)
app.command("export")(export)
app.command("plot")(plot)
app.command("models")(models)
app.command("reproduce")(reproduce)

# Older spellings, kept working (hidden from --help) so that scripts and docs written with them still run.
ALIASES: tuple[tuple[typer.Typer, str, Callable[..., None]], ...] = (
    (app, "train-detector", train_detector), (app, "eval-detector", eval_detector),
    (app, "ship-detector", ship_detector), (app, "darknet-detector", darknet_detector),
    (app, "ship-agent", ship_agent), (app, "detect", detect), (weights_app, "mirror-symmetrise", mirror_symmetrise),
    (weights_app, "average", average), (weights_app, "ensemble", ensemble))
for _group, _name, _command in ALIASES:
    _group.command(_name, hidden=True)(_command)


def main() -> None:
    app()
