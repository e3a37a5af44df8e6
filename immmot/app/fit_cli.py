"""``immmot fit``: estimate the tracker's noise from labelled data and write it as a preset (:mod:`immmot.fit`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer


def fit(
    out: Annotated[Path, typer.Option(help="Preset to write (YAML); `immmot track --config` takes it.")],
    dataroot: Annotated[Optional[Path], typer.Option(help="nuScenes dataroot (synthetic or real).")] = None,
    detections: Annotated[Optional[Path], typer.Option(
        help="Detection results JSON (nuScenes format; for --av2-log keyed by timestamp).")] = None,
    version: Annotated[str, typer.Option(help="Dataset version folder.")] = "v1.0-synth",
    split: Annotated[str, typer.Option(
        help="Split to learn from: a training split (never the one you evaluate on).")] = "synth_train",
    config: Annotated[Optional[Path], typer.Option(
        help="Base preset: what is not fitted, and the fit's starting point (default: the source's preset).")] = None,
    classes: Annotated[Optional[str], typer.Option(help="Comma-separated classes to fit (default: all).")] = None,
    av2_log: Annotated[Optional[Path], typer.Option(help="Argoverse 2 sensor log folder.")] = None,
    simulate_detections: Annotated[bool, typer.Option(
        help="AV2: detections from the simulated detector applied to the log's ground truth.")] = False,
    kitti_detections: Annotated[Optional[Path], typer.Option(
        help="KITTI: root holding pointrcnn_<Class>_<split>/<seq>.txt (one class: its preset is the base).")] = None,
    kitti_calib: Annotated[Optional[Path], typer.Option(help="KITTI: folder of <seq>.txt calibration files.")] = None,
    kitti_labels: Annotated[Optional[Path], typer.Option(help="KITTI: folder of <seq>.txt label files.")] = None,
    kitti_classes: Annotated[Optional[str], typer.Option(
        help="KITTI: the class to fit (Car, Pedestrian, Cyclist).")] = None,
    seqs: Annotated[Optional[str], typer.Option(help="KITTI: comma-separated sequences.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the measurement noise the likelihoods are computed on.")] = 0,
    force: Annotated[bool, typer.Option(help="Replace an existing preset file.")] = False,
) -> None:
    """Fit R per class, Q per motion model and the IMM's transitions on labelled data; write a preset."""
    from immmot.app.cli import _tuple, user_errors

    user_errors(_fit)(out, dataroot, detections, version, split, config, _tuple(classes), av2_log,
                      simulate_detections, kitti_detections, kitti_calib, kitti_labels, _tuple(kitti_classes),
                      _tuple(seqs), seed, force)


def _fit(out, dataroot, detections, version, split, config, classes, av2_log, simulate_detections,
         kitti_detections, kitti_calib, kitti_labels, kitti_classes, seqs, seed, force) -> None:
    import time

    from immmot.app.sources import SourceOptions, open_source
    from immmot.classes import TRACKING_CLASSES
    from immmot.errors import InputError
    from immmot.fit.preset import derive_reference, fit, provenance, render_preset
    from immmot.io.atomic import atomic_file, check_writable, refuse_existing
    from immmot.warmup import warm_up

    if out.suffix not in (".yaml", ".yml"):
        raise InputError(f"{out}: a preset is a YAML file (end it in .yaml)")
    refuse_existing(out, force)
    check_writable(out, "preset")
    opts = SourceOptions(dataroot=dataroot, detections=detections, version=version, split=split, config=config,
                         av2_log=av2_log, simulate_detections=simulate_detections,
                         seed=seed, kitti_detections=kitti_detections, kitti_calib=kitti_calib,
                         kitti_labels=kitti_labels, kitti_classes=kitti_classes, seqs=seqs)
    opts.check()
    if opts.is_kitti and config is None and (kitti_classes is None or len(kitti_classes) != 1):
        raise InputError("--kitti-classes: fit one KITTI class at a time (its preset kitti_<class>.yaml is the base)")
    unknown = [c for c in classes or () if c not in TRACKING_CLASSES]
    if unknown:
        raise InputError(f"--classes: unknown class {unknown[0]!r}; classes: {', '.join(TRACKING_CLASSES)}")
    source, cfg, base_path = open_source(opts, labels_required=True)
    for line in source.describe():
        typer.echo(line, err=line.startswith("warning:"))
    if opts.is_kitti and classes is None:
        from immmot.data.kitti.reader import TRACKING_CLASS_OF

        classes = tuple(TRACKING_CLASS_OF[c] for c in source.layout.classes)
    warm_up([cfg], typer.echo)
    t0 = time.perf_counter()
    result = fit(source.frames(False), cfg, seed=seed, classes=classes, echo=typer.echo)
    data = str(dataroot or av2_log or kitti_detections)
    prov = provenance(data, version if dataroot else None, split if dataroot or kitti_detections else None,
                      str(base_path))
    text = render_preset(result, derive_reference(base_path, out), prov)
    with atomic_file(out, overwrite=force) as f:
        f.write(text)
    typer.echo(f"wrote {out} (fitted in {time.perf_counter() - t0:.0f} s); track with `immmot track --config {out}`")
