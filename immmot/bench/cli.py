"""``immmot bench``: accuracy (the paper's ablations on a synthetic world) and speed."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Optional

import typer

bench_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="Benchmarks: accuracy (the paper's ablations, devkit metrics) and speed.")


def _workers_default() -> int:
    return os.cpu_count() or 1


@bench_app.command()
def accuracy(
    out: Annotated[Path, typer.Option(help="Results folder (JSON, markdown, PNG plots).")] = Path("results/accuracy"),
    scenes: Annotated[int, typer.Option(help="Scenes of the benchmark world (val split).")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the benchmark world.")] = 11,
    workers: Annotated[int, typer.Option(help="Parallel processes (default: cores).")] = 0,
    quick: Annotated[bool, typer.Option(help="A one-scene world: a smoke test (a few minutes on 2 cores).")] = False,
    only: Annotated[str, typer.Option(help="Comma-separated parts: table3,models,lifecycle,dbse,motion.")] = "",
    force: Annotated[bool, typer.Option(help="Replace an existing results folder.")] = False,
    train_scenes: Annotated[int, typer.Option(
        help="Scenes of the training world the noise is fitted on (0: no fit; other scenes than the evaluated).")] = 20,
    train_seed: Annotated[Optional[int], typer.Option(
        help="Seed of the training world (default: --seed + 1000).")] = None,
    devkit: Annotated[bool, typer.Option(
        help="Score with the nuScenes devkit itself instead of the fast evaluation (same metrics, slower).")] = False,
) -> None:
    """Table 3 (DBSE / IMM / DW on and off), IMM vs single models per class, DW vs count/confidence
    lifecycles, the DBSE FP/FN analysis and one-step motion-model accuracy, with the devkit's metrics."""
    from immmot.bench.accuracy import run_accuracy
    from immmot.app.cli import user_errors

    user_errors(run_accuracy)(out, scenes=scenes, seed=seed, workers=workers or _workers_default(), quick=quick,
                              only=[s.strip() for s in only.split(",") if s.strip()], force=force, devkit=devkit,
                              train_scenes=train_scenes, train_seed=train_seed,
                              echo=typer.echo)


@bench_app.command()
def speed(
    out: Annotated[Path, typer.Option(help="Results folder (JSON, markdown, PNG plots).")] = Path("results/speed"),
    quick: Annotated[bool, typer.Option(help="Small sizes and few repeats: a smoke test.")] = False,
    force: Annotated[bool, typer.Option(help="Replace an existing results folder.")] = False,
) -> None:
    """Frames/s and time per stage at CenterPoint density, with and without the recording; scaling
    with objects per frame and with workers; real CenterPoint density; peak memory; per-track baseline."""
    from immmot.bench.speed import run_speed
    from immmot.app.cli import user_errors

    user_errors(run_speed)(out, quick=quick, force=force, echo=typer.echo)
