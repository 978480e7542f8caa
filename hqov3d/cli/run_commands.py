"""Commands that make, refine, export and score pseudo-labels: ``propose``, ``train-denoiser``, ``refine``,
``export``, ``evaluate``, ``compare``. Each builds its configs in :mod:`hqov3d.cli.options`' one way."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.cli.app import app, fail_if_nothing_worked
from hqov3d.cli.options import (
    DATA_HELP,
    BackendOpt,
    ConfigOpt,
    OverwriteOpt,
    RayAddressOpt,
    SetOpt,
    WorkersOpt,
    command_values,
    dataset_spec,
    effective,
    part,
    with_data_options,
)
from hqov3d.cli.track_command import report, tracking_config


def export_line(summary, out: Path) -> str:
    """What ``export`` says of an :class:`~hqov3d.pipeline.export.ExportSummary`."""
    review, labels = summary.review, summary.labels
    return (f"exported {summary.frames} frames ({labels['base']} base-class boxes, {labels['pseudo']} pseudo-labels "
            f">= {summary.score_threshold}"
            + (f" or accepted; review: {review['rejected']} rejected, {labels['reviewed']} reviewed" if review else "")
            + f") -> {out}"
            + (f"; {summary.frames_left_out} frames without a complete record left out"
               if summary.frames_left_out else ""))


def _names(text: str | None) -> list[str] | None:
    """A comma-separated list as given (None: not given; an empty one stays empty, which the command refuses)."""
    return None if text is None else [t.strip() for t in text.split(",") if t.strip()]


@app.command()
@with_data_options
def propose(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    out: Annotated[Path, typer.Option("--out", help="Output folder (resumable).")],
    classes: Annotated[Optional[str], typer.Option(help="Comma-separated classes (default: the paper's novel "
                                                        "classes truck,bus,motorcycle,traffic_cone).")] = None,
    method: Annotated[Optional[str], typer.Option(help="imcv (HQ-OV3D), baseline (the official Find n' Propagate "
                                                       "box seeker) or baseline-ray (the earlier variant: ray through "
                                                       "the box centre, ground removed, BEV NMS across cameras).")
                      ] = None,
    seeker: Annotated[Optional[str], typer.Option(help="gt2d, file, grounding-dino or owlv2.")] = None,
    masks: Annotated[Optional[str], typer.Option(help="box, sam or oracle (synthetic instance masks).")] = None,
    detections: Annotated[Optional[Path], typer.Option(help="Detections for --seeker file: a JSON (Lines) file, or "
                                                            "a folder of KITTI-format <frame>.txt files with a score "
                                                            "column.")] = None,
    model_dir: Annotated[Optional[Path], typer.Option(help="Local weights of the 2D detector.")] = None,
    sam_dir: Annotated[Optional[Path], typer.Option(help="Local SAM weights.")] = None,
    device: Annotated[Optional[str], typer.Option(help="Torch device for 2D models (cpu, cuda).")] = None,
    workers: WorkersOpt = None,
    limit: Annotated[Optional[int], typer.Option(min=1, help="Only the first N frames.")] = None,
    backend: BackendOpt = None, address: RayAddressOpt = None,
    temporal: Annotated[bool, typer.Option("--temporal", help="Then track them (hqov3d track, settings from the "
                                                              "config file's [track] table): per-frame boxes in "
                                                              "OUT/per_frame, tracked ones in OUT/tracked.")] = False,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """3D box proposals for the requested classes from 2D boxes (IMCV or the baseline)."""
    from hqov3d.pipeline.propose import ProposeConfig, run_propose
    from hqov3d.pipeline.runner import RunOptions

    seeker_flags = {"seeker": seeker, "masks": masks, "detections": detections and str(detections),
                    "model_dir": model_dir and str(model_dir), "sam_dir": sam_dir and str(sam_dir), "device": device}
    values = command_values("propose", config, set_, classes=_names(classes), method=method, seeker=seeker_flags,
                            data=data_flags, run={"workers": workers, "limit": limit, "backend": backend,
                                                  "address": address})
    cfg, spec, run = part(ProposeConfig, values), dataset_spec(data, values), part(RunOptions, values, "run")
    if temporal:
        tracking, _ = tracking_config(config, None)  # checked before the per-frame run starts
    per_frame = out / "per_frame" if temporal else out
    summary = run_propose(spec, cfg, per_frame, run, overwrite=overwrite)
    fail_if_nothing_worked(summary, "propose")
    typer.echo(f"{summary.proposals} proposals from {summary.detections} detections in "
               f"{summary.ok_frames}/{summary.frames} frames -> {per_frame} "
               f"({summary.mean_ms_per_frame.get('total', 0):.0f} ms/frame; {len(summary.failed)} failed)")
    if temporal:
        from hqov3d.pipeline.track import run_track

        report(run_track(per_frame, spec, out / "tracked", tracking, run, overwrite=overwrite), out / "tracked")


@app.command("train-denoiser")
@with_data_options
def train_denoiser_cmd(
    data: Annotated[list[Path], typer.Argument(help="Training data, one dataset or several mixed (each auto-detected; "
                                                    "only their base-class annotations are read).")],
    out: Annotated[Path, typer.Option("--out", help="Checkpoint folder (resumes when it holds one).")],
    base_classes: Annotated[Optional[str], typer.Option(help="Comma-separated annotated classes (default: the "
                                                             "paper's six).")] = None,
    novel_classes: Annotated[Optional[str], typer.Option(help="Comma-separated unannotated classes.")] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Epochs.")] = None,
    batch: Annotated[Optional[int], typer.Option(help="Frames per step, over all processes under torchrun.")] = None,
    lr: Annotated[Optional[float], typer.Option(help="AdamW learning rate.")] = None,
    device: Annotated[Optional[str], typer.Option(help="cpu or cuda.")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed.")] = None,
    restart: Annotated[bool, typer.Option(help="Start over even if --out holds a checkpoint.")] = False,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """Train the ACA denoiser on base-class ground truth of one or more datasets (multi-GPU: run it under torchrun)."""
    from hqov3d.denoiser.config import DenoiserConfig
    from hqov3d.pipeline.train import run_train_denoiser

    values = command_values("denoiser", config, set_, base_classes=_names(base_classes),
                            novel_classes=_names(novel_classes), data=data_flags,
                            train={"epochs": epochs, "batch_frames": batch, "lr": lr, "device": device, "seed": seed})
    cfg = part(DenoiserConfig, values)
    summary = run_train_denoiser([dataset_spec(d, values) for d in data], cfg, out, restart=restart,
                                 overwrite=overwrite)
    typer.echo(f"trained {summary.epochs} epochs on {summary.frames} frames -> {out} "
               f"(last loss {summary.last_loss or float('nan'):.4f}, {summary.steps_per_second or 0:.1f} steps/s)")


@app.command()
@with_data_options
def refine(
    proposals: Annotated[Path, typer.Argument(help="A propose output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the proposals came from.")],
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A train-denoiser folder.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (resumable).")],
    t_start: Annotated[Optional[int], typer.Option(help="DDIM start step (default: the checkpoint's).")] = None,
    steps: Annotated[Optional[int], typer.Option(help="DDIM steps (default: the checkpoint's).")] = None,
    iou_weight: Annotated[Optional[float], typer.Option(help="Fused score weight of the predicted IoU "
                                                             "(default 0.6).")] = None,
    gate: Annotated[Optional[bool], typer.Option("--gate/--no-gate", help="Keep a proposal unrefined unless the "
                                                                          "denoiser rates its refined box higher "
                                                                          "(default; --no-gate: refine every box, "
                                                                          "the paper's).", show_default=False)] = None,
    fuse_with: Annotated[Optional[str], typer.Option(help="Fuse the predicted IoU with the proposal's confidence "
                                                          "('proposal', the default: it carries the generator's "
                                                          "evidence) or with the 2D score ('2d', the paper's; 1 for "
                                                          "every GT2D box).")] = None,
    device: Annotated[Optional[str], typer.Option(help="cpu (default) or cuda.")] = None,
    workers: WorkersOpt = None, backend: BackendOpt = None, address: RayAddressOpt = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """Refine proposals with the ACA denoiser; scores become 0.6 IoU_pred + 0.4 of the proposal's confidence."""
    from hqov3d.pipeline.refine import RefineConfig, run_refine
    from hqov3d.pipeline.runner import RunOptions

    values = command_values("refine", config, set_, t_start=t_start, steps=steps, iou_weight=iou_weight, gate=gate,
                            fuse_with=fuse_with, device=device, data=data_flags,
                            run={"workers": workers, "backend": backend, "address": address})
    cfg, spec, run = part(RefineConfig, values), dataset_spec(data, values), part(RunOptions, values, "run")
    summary = run_refine(proposals, spec, checkpoint, out, cfg, run, overwrite=overwrite)
    fail_if_nothing_worked(summary, "refine")
    rate = summary.boxes_per_second
    typer.echo(f"refined {summary.proposals} boxes in {summary.ok_frames}/{summary.frames} frames -> {out}"
               + (f" ({rate:.0f} boxes/s)" if rate else ""))


@app.command()
@with_data_options
def export(
    pred: Annotated[Path, typer.Argument(help="A propose/refine output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the predictions are for.")],
    out: Annotated[Path, typer.Option("--out", help="Info .pkl (mmdet3d, openpcdet) or folder (kitti: label_2/).")],
    to: Annotated[Optional[str], typer.Option("--to", help="mmdet3d (v2 infos, the default), openpcdet (nuScenes "
                                                           "infos) or kitti (label_2).")] = None,
    base_classes: Annotated[Optional[str], typer.Option(help="Annotated classes whose ground truth is kept "
                                                             "(default: the paper's six base classes).")] = None,
    score_threshold: Annotated[Optional[float], typer.Option(help="Pseudo-labels scoring lower are left out "
                                                                  "(default 0.3).")] = None,
    decisions: Annotated[Optional[Path], typer.Option("--decisions", help="A review decisions JSON of this run "
                                                      "(hqov3d review): rejected boxes dropped, edits applied, "
                                                      "reviewed ones marked is_reviewed.")] = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """Base-class ground truth + pseudo-labels as training infos/labels for mmdetection3d, OpenPCDet or KITTI."""
    from hqov3d.pipeline.export import ExportConfig, run_export

    values = command_values("export", config, set_, to=to, base_classes=_names(base_classes),
                            score_threshold=score_threshold, decisions=decisions and str(decisions), data=data_flags)
    cfg, spec = part(ExportConfig, values), dataset_spec(data, values)
    summary = run_export(pred, spec, out, cfg, overwrite=overwrite)
    typer.echo(export_line(summary, out))


@app.command()
@with_data_options
def evaluate(
    pred: Annotated[Path, typer.Argument(help="A propose/refine output folder, or a nuScenes results JSON.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the predictions are for.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for metrics.json, report.md and the plots.")],
    classes: Annotated[Optional[str], typer.Option(help="Comma-separated classes (default: the run's).")] = None,
    base: Annotated[Optional[str], typer.Option(help="Base classes (default: the paper's among --classes).")] = None,
    novel: Annotated[Optional[str], typer.Option(help="Novel classes (default: the paper's among --classes).")] = None,
    min_points: Annotated[Optional[int], typer.Option(help="Ground truth with fewer LiDAR points is left out "
                                                           "(default 1).")] = None,
    all_gt: Annotated[Optional[bool], typer.Option("--all-gt", help="Count ground truth no camera of its frame sees "
                                                                    "too (default: only what a camera sees can be "
                                                                    "found).", show_default=False)] = None,
    decisions: Annotated[Optional[Path], typer.Option("--decisions", help="A review decisions JSON of this run "
                                                      "(hqov3d review): quality before and after it, side by "
                                                      "side.")] = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """nuScenes metrics (devkit) and pseudo-label quality of a run, base vs novel."""
    from hqov3d.evaluation.report import console_lines
    from hqov3d.pipeline.evaluate import EvaluateConfig, run_evaluate

    values = command_values("evaluate", config, set_, classes=_names(classes), base=_names(base),
                            novel=_names(novel), min_points=min_points, all_gt=all_gt,
                            decisions=decisions and str(decisions), data=data_flags)
    cfg, spec = part(EvaluateConfig, values), dataset_spec(data, values)
    report = run_evaluate(spec.open(), pred, out, cfg, spec.split, config=effective(evaluate=cfg, data=spec),
                          overwrite=overwrite)
    typer.echo("\n".join(console_lines(report, out)))


@app.command()
def compare(
    runs: Annotated[list[str], typer.Argument(help="NAME=EVALUATION_DIR pairs (folders written by evaluate).")],
    subset: Annotated[Optional[str], typer.Option(help="all, base or novel (default novel).")] = None,
    config: ConfigOpt = None, set_: SetOpt = None,
) -> None:
    """Print evaluations side by side, shaped like the paper's tables (AP per class, mAP, NDS, box quality)."""
    from hqov3d.pipeline.evaluate import CompareConfig, compare_runs

    cfg = part(CompareConfig, command_values("compare", config, set_, subset=subset))
    pairs = []
    for item in runs:
        name, sep, folder = item.partition("=")
        if not sep:
            raise typer.BadParameter(f"expected NAME=EVALUATION_DIR, got {item!r}")
        pairs.append((name, Path(folder)))
    typer.echo(compare_runs(pairs, cfg))
