"""The ``immmot sweep`` command (typer): parses the options and calls :func:`immmot.app.sweep.run_sweep`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from immmot.config.presets import TRACKER_PRESET, preset


def sweep(
    dataroot: Annotated[Path, typer.Option(help="nuScenes dataroot (synthetic or real).")],
    detections: Annotated[Path, typer.Option(help="Detection results JSON (nuScenes format).")],
    out: Annotated[Path, typer.Option(help="Folder to write: sweep.json, sweep.md, PNG plots, best.yaml.")],
    version: Annotated[str, typer.Option(help="Dataset version folder.")] = "v1.0-synth",
    split: Annotated[str, typer.Option(
        help="Split to track and score (tune on a training split, keep the validation split for the end).")
    ] = "synth_train",
    config: Annotated[Path, typer.Option(help="Base tracker config (YAML preset).")] = preset(TRACKER_PRESET),
    set_: Annotated[Optional[list[str]], typer.Option(
        "--set", help="Fix a config key for every trial: a.b.c=value (repeatable).")] = None,
    grid: Annotated[Optional[list[str]], typer.Option(
        help="Grid axis KEY=v1,v2,... (repeatable; every combination of the axes is a trial).")] = None,
    search: Annotated[Optional[list[str]], typer.Option(
        help="Optuna search range: KEY=LO:HI (float), KEY=LO:HI:log, KEY=LO:HI:int or KEY=a|b|c (repeatable).")
    ] = None,
    trials: Annotated[Optional[int], typer.Option(help="Trials of a --search (default 20).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the search's sampler.")] = 0,
    sampler: Annotated[str, typer.Option(help="Sampler of a --search: tpe or random.")] = "tpe",
    metric: Annotated[str, typer.Option(
        help="Objective: amota, amotp, mota, recall, mt, ml, ids, fp, fn, tp, frag (overall) or METRIC:CLASS "
             "(e.g. amota:car); maximised or minimised as the metric asks.")] = "amota",
    backend: Annotated[Optional[str], typer.Option(
        help="ray (default when Ray is installed) or pool (a local process pool).")] = None,
    address: Annotated[Optional[str], typer.Option(
        help="An existing Ray cluster, HOST:PORT or ray://HOST:PORT (default: a local Ray started and stopped "
             "here). Its nodes need immmot installed and the dataroot, detections and config at the same paths: "
             "a trial is sent as those paths plus its overrides, never as data.")] = None,
    workers: Annotated[Optional[int], typer.Option(
        help="Trials at a time (default: the cores, or the cluster's CPUs with --address).")] = None,
    force: Annotated[bool, typer.Option(help="Replace an existing --out made by immmot sweep.")] = False,
) -> None:
    """Parameter sweep of the tracker: a grid or an Optuna search over config keys, each trial tracked and
    scored (fast evaluation) on Ray or a local process pool; writes a table, plots and the best preset."""
    from immmot.app.cli import user_errors
    from immmot.app.sweep import SweepData, run_sweep

    user_errors(run_sweep)(out, SweepData(str(dataroot), str(detections), version, split), config=config,
                           fixed=list(set_ or []), grid=list(grid or []), search=list(search or []), trials=trials,
                           seed=seed, sampler=sampler, metric=metric, backend=backend, address=address,
                           workers=workers, force=force, echo=typer.echo, warn=lambda s: typer.echo(s, err=True))
