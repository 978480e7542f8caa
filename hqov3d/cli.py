"""Command line: a thin layer over the package (``hqov3d --help``)."""
from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.data.errors import DataError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="High-quality 3D box pseudo-labels for unannotated classes (HQ-OV3D).")
log = logging.getLogger("hqov3d")

ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML config file (see hqov3d/config.py).")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="Override a config key: key=value (TOML).")]
DATA_HELP = "nuScenes dataroot, info .pkl, KITTI (object or tracking) root or Argoverse 1 log(s)."
FormatOpt = Annotated[str, typer.Option("--format", help="auto, nuscenes, mmdet3d, kitti, kitti-tracking or "
                                                         "argoverse.")]
VersionOpt = Annotated[Optional[str], typer.Option("--version", help="nuScenes table version (default: the only one).")]
SplitOpt = Annotated[Optional[str], typer.Option("--split", help="nuScenes split (predefined or splits.json), "
                                                                 "KITTI split folder, KITTI tracking sequences or "
                                                                 "Argoverse logs (comma-separated).")]
SweepsOpt = Annotated[int, typer.Option("--sweeps", min=1, help="LiDAR sweeps merged per frame.")]
DataRootOpt = Annotated[Optional[Path], typer.Option("--data-root", help="Where an info file's paths point.")]
ConventionOpt = Annotated[str, typer.Option("--box-convention", help="Legacy info boxes: auto, mmdet3d-v0, lwh.")]
NonfiniteOpt = Annotated[str, typer.Option("--nonfinite", help="NaN/inf points: error or drop.")]
BackendOpt = Annotated[str, typer.Option("--backend", help="local (worker processes) or ray (Ray tasks; "
                                                           "pip install 'hqov3d[ray]').")]
RayAddressOpt = Annotated[Optional[str], typer.Option("--address", help="Ray cluster address (default: start a "
                                                                        "local Ray instance of --workers CPUs).")]


@app.callback()
def main_options(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", datefmt="%H:%M:%S")


def _open(data: Path, fmt: str, version, split, sweeps, data_root, box_convention, nonfinite):
    from hqov3d.data import open_dataset

    return open_dataset(data, fmt, version=version, split=split, sweeps=sweeps, data_root=data_root,
                        box_convention=box_convention, nonfinite=nonfinite)


@app.command()
def synth(
    out: Annotated[Path, typer.Option("--out", help="Output dataset root.")],
    scenes: Annotated[Optional[int], typer.Option(help="Number of scenes.")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Master seed.")] = None,
    samples_per_scene: Annotated[Optional[int], typer.Option(help="Keyframes per scene (2 Hz).")] = None,
    sweeps_per_sample: Annotated[Optional[int], typer.Option(help="Non-key LiDAR sweeps before each keyframe.")] = None,
    workers: Annotated[Optional[int], typer.Option(help="Parallel processes.")] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Write a synthetic dataset in the nuScenes v1.0 layout (the built-in default data)."""
    from hqov3d.config import load_config
    from hqov3d.synth.world import SynthConfig, generate_world

    cfg = load_config(SynthConfig, "synth", config, set_, scenes=scenes, seed=seed,
                      samples_per_scene=samples_per_scene, sweeps_per_sample=sweeps_per_sample, workers=workers)
    summary = generate_world(out, cfg)
    (Path(out) / "synth_summary.json").write_text(json.dumps(summary, indent=1))
    fps = summary["frames_per_second"]
    typer.echo(f"wrote {summary['frames']} frames in {summary['scenes']} scenes to {out} "
               f"(version {summary['version']}, splits {', '.join(summary['splits'])}); "
               f"{summary['points_per_frame']['mean']:.0f} points/frame"
               + (f", {fps:.2f} frames/s with {cfg.workers} worker(s)" if fps else " (all scenes were already there)"))


@app.command("synth-stats")
def synth_stats(
    infos_dir: Annotated[Path, typer.Argument(help="Folder with nuscenes_infos_val.pkl and "
                                                   "nuscenes_dbinfos_train.pkl.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write the statistics JSON.")],
) -> None:
    """Derive the synthetic world's statistics table from real nuScenes v1.0-mini annotations."""
    from hqov3d.synth.stats import derive_stats

    stats = derive_stats(infos_dir / "nuscenes_infos_val.pkl", infos_dir / "nuscenes_dbinfos_train.pkl")
    out.write_text(json.dumps(stats, indent=1))
    typer.echo(f"wrote statistics of {stats['boxes']} boxes in {stats['frames']} frames to {out}")


@app.command()
def info(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
) -> None:
    """What loads from a dataset: frames, cameras, classes, box counts."""
    ds = _open(data, fmt, version, split, sweeps, data_root, box_convention, nonfinite)
    typer.echo("\n".join(ds.summary().lines()))


@app.command()
def show(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNGs.")],
    frame: Annotated[str, typer.Option("--frame", help="Frame id / sample token, or an index.")] = "0",
    predictions: Annotated[Optional[Path], typer.Option(help="A propose/refine output folder or a nuScenes results "
                                                             "JSON to overlay (dashed in BEV, white in cameras).")
                           ] = None,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
) -> None:
    """Bird's-eye view and camera pictures of one frame with its boxes (and predictions)."""
    from hqov3d.viz import load_predictions, render_frame

    ds = _open(data, fmt, version, split, sweeps, data_root, box_convention, nonfinite)
    fr = ds.load_frame(ds.resolve_frame_id(frame))
    boxes, names = load_predictions(predictions, fr.frame_id, ds) if predictions else (None, None)
    for path in render_frame(fr, out, boxes, names):
        typer.echo(str(path))


@app.command()
def propose(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    out: Annotated[Path, typer.Option("--out", help="Output folder (resumable).")],
    classes: Annotated[Optional[str], typer.Option(help="Comma-separated classes (default: the paper's novel "
                                                        "classes truck,bus,motorcycle,traffic_cone).")] = None,
    method: Annotated[Optional[str], typer.Option(help="imcv (HQ-OV3D) or baseline (Find n' Propagate).")] = None,
    seeker: Annotated[Optional[str], typer.Option(help="gt2d, file, grounding-dino or owlv2.")] = None,
    masks: Annotated[Optional[str], typer.Option(help="box, sam or oracle (synthetic instance masks).")] = None,
    detections: Annotated[Optional[Path], typer.Option(help="Detections file for --seeker file.")] = None,
    model_dir: Annotated[Optional[Path], typer.Option(help="Local weights of the 2D detector.")] = None,
    sam_dir: Annotated[Optional[Path], typer.Option(help="Local SAM weights.")] = None,
    device: Annotated[Optional[str], typer.Option(help="Torch device for 2D models (cpu, cuda).")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes.")] = 1,
    limit: Annotated[Optional[int], typer.Option(min=1, help="Only the first N frames.")] = None,
    backend: BackendOpt = "local", address: RayAddressOpt = None,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
    config: ConfigOpt = None, set_: SetOpt = None,
) -> None:
    """3D box proposals for the requested classes from 2D boxes (IMCV or the baseline)."""
    from hqov3d.config import load_config
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.propose import ProposeConfig
    from hqov3d.pipeline.runner import run_propose

    seeker_opts = {k: v for k, v in {"seeker": seeker, "masks": masks, "detections": detections and str(detections),
                                     "model_dir": model_dir and str(model_dir), "sam_dir": sam_dir and str(sam_dir),
                                     "device": device}.items() if v is not None}
    extra = {"seeker": seeker_opts} if seeker_opts else {}
    cfg = load_config(ProposeConfig, "propose", config, set_, method=method,
                      classes=classes.split(",") if classes else None, **extra)
    spec = DatasetSpec(str(data), fmt, version, split, sweeps, data_root and str(data_root), box_convention, nonfinite)
    summary = run_propose(spec, cfg, out, workers=workers, limit=limit, backend=backend, ray_address=address)
    t = summary["mean_ms_per_frame"]
    typer.echo(f"{summary['proposals']} proposals from {summary['detections']} detections in "
               f"{summary['frames'] - len(summary['failed'])}/{summary['frames']} frames -> {out} "
               f"({t.get('total', 0):.0f} ms/frame; {len(summary['failed'])} failed)")


@app.command("train-denoiser")
def train_denoiser_cmd(
    data: Annotated[list[Path], typer.Argument(help="Training data, one dataset or several mixed (each auto-detected; "
                                                    "only their base-class annotations are read).")],
    out: Annotated[Path, typer.Option("--out", help="Checkpoint folder (resumes when it holds one).")],
    base_classes: Annotated[Optional[str], typer.Option(help="Comma-separated annotated classes (default: the "
                                                             "paper's six).")] = None,
    novel_classes: Annotated[Optional[str], typer.Option(help="Comma-separated unannotated classes.")] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Epochs.")] = None,
    batch: Annotated[Optional[int], typer.Option(help="Frames per step, over all processes under "
                                                                 "torchrun.")] = None,
    lr: Annotated[Optional[float], typer.Option(help="AdamW learning rate.")] = None,
    device: Annotated[Optional[str], typer.Option(help="cpu or cuda.")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Seed.")] = None,
    restart: Annotated[bool, typer.Option(help="Start over even if --out holds a checkpoint.")] = False,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
    config: ConfigOpt = None, set_: SetOpt = None,
) -> None:
    """Train the ACA denoiser on base-class ground truth of one or more datasets (multi-GPU: run it under torchrun)."""
    from hqov3d.config import load_config
    from hqov3d.data import DatasetSpec
    from hqov3d.denoiser.config import DenoiserConfig
    from hqov3d.pipeline.train import run_train_denoiser

    train = {k: v for k, v in {"epochs": epochs, "batch_frames": batch, "lr": lr, "device": device,
                               "seed": seed}.items() if v is not None}
    cfg = load_config(DenoiserConfig, "denoiser", config, set_,
                      base_classes=base_classes.split(",") if base_classes else None,
                      novel_classes=novel_classes.split(",") if novel_classes else None,
                      **({"train": train} if train else {}))
    specs = [DatasetSpec(str(d), fmt, version, split, sweeps, data_root and str(data_root), box_convention, nonfinite)
             for d in data]
    summary = run_train_denoiser(specs, cfg, out, restart=restart)
    last = summary["history"][-1] if summary["history"] else {}
    typer.echo(f"trained {summary['epochs']} epochs on {summary['frames']} frames -> {out} "
               f"(last loss {last.get('loss') or float('nan'):.4f}, {last.get('steps_per_second') or 0:.1f} steps/s)")


@app.command()
def refine(
    proposals: Annotated[Path, typer.Argument(help="A propose output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the proposals came from.")],
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="A train-denoiser folder.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (resumable).")],
    t_start: Annotated[Optional[int], typer.Option(help="DDIM start step (default: the checkpoint's).")] = None,
    steps: Annotated[Optional[int], typer.Option(help="DDIM steps (default: the checkpoint's).")] = None,
    iou_weight: Annotated[Optional[float], typer.Option(help="Fused score weight of the predicted IoU "
                                                             "(default 0.6).")] = None,
    gate: Annotated[bool, typer.Option("--gate/--no-gate", help="Keep a proposal unrefined unless the denoiser rates "
                                                                "its refined box higher (--no-gate: refine every "
                                                                "box, the paper's).")] = True,
    fuse_with: Annotated[str, typer.Option(help="Fuse the predicted IoU with the proposal's confidence ('proposal', "
                                                "which carries the generator's evidence) or with the 2D score "
                                                "('2d', the paper's; 1 for every GT2D box).")] = "proposal",
    device: Annotated[str, typer.Option(help="cpu or cuda.")] = "cpu",
    backend: BackendOpt = "local", address: RayAddressOpt = None,
    workers: Annotated[int, typer.Option(min=1, help="CPUs of the local Ray instance (--backend ray).")] = 1,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
) -> None:
    """Refine proposals with the ACA denoiser; scores become 0.6 IoU_pred + 0.4 score_2d."""
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.refine import run_refine

    spec = DatasetSpec(str(data), fmt, version, split, sweeps, data_root and str(data_root), box_convention, nonfinite)
    summary = run_refine(proposals, spec, checkpoint, out, device, t_start, steps, iou_weight, backend=backend,
                         ray_address=address, workers=workers, gate=gate, fuse_with=fuse_with)
    rate = summary.get("boxes_per_second")
    typer.echo(f"refined {summary['proposals']} boxes in {summary['frames'] - len(summary['failed'])}/"
               f"{summary['frames']} frames -> {out}" + (f" ({rate:.0f} boxes/s)" if rate else ""))


@app.command()
def export(
    pred: Annotated[Path, typer.Argument(help="A propose/refine output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the predictions are for.")],
    out: Annotated[Path, typer.Option("--out", help="Info .pkl (mmdet3d, openpcdet) or folder (kitti: label_2/).")],
    to: Annotated[str, typer.Option("--to", help="mmdet3d (v2 infos), openpcdet (nuScenes infos) or kitti "
                                                 "(label_2).")] = "mmdet3d",
    base_classes: Annotated[Optional[str], typer.Option(help="Annotated classes whose ground truth is kept "
                                                             "(default: the paper's six base classes).")] = None,
    score_threshold: Annotated[float, typer.Option(help="Pseudo-labels scoring lower are left out.")] = 0.3,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
) -> None:
    """Base-class ground truth + pseudo-labels as training infos/labels for mmdetection3d, OpenPCDet or KITTI."""
    from hqov3d.classes import BASE_CLASSES
    from hqov3d.data import DatasetSpec
    from hqov3d.pipeline.export import run_export

    spec = DatasetSpec(str(data), fmt, version, split, 1, data_root and str(data_root), box_convention, nonfinite)
    base = tuple(base_classes.split(",")) if base_classes else BASE_CLASSES
    summary = run_export(pred, spec, out, to, base, score_threshold)
    typer.echo(f"exported {summary['frames']} frames ({summary['labels']['base']} base-class boxes, "
               f"{summary['labels']['pseudo']} pseudo-labels >= {score_threshold}) -> {out}"
               + (f"; {summary['frames_left_out']} frames without a complete record left out"
                  if summary["frames_left_out"] else ""))


@app.command()
def evaluate(
    pred: Annotated[Path, typer.Argument(help="A propose/refine output folder, or a nuScenes results JSON.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the predictions are for.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for metrics.json, report.md and the plots.")],
    classes: Annotated[Optional[str], typer.Option(help="Comma-separated classes (default: the run's).")] = None,
    base: Annotated[Optional[str], typer.Option(help="Base classes (default: the paper's among --classes).")] = None,
    novel: Annotated[Optional[str], typer.Option(help="Novel classes (default: the paper's among --classes).")] = None,
    min_points: Annotated[int, typer.Option(help="Ground truth with fewer LiDAR points is left out.")] = 1,
    all_gt: Annotated[bool, typer.Option("--all-gt", help="Count ground truth no camera of its frame sees too "
                                                          "(default: only what a camera sees can be found).")] = False,
    fmt: FormatOpt = "auto", version: VersionOpt = None, split: SplitOpt = None, sweeps: SweepsOpt = 1,
    data_root: DataRootOpt = None, box_convention: ConventionOpt = "auto", nonfinite: NonfiniteOpt = "error",
) -> None:
    """nuScenes metrics (devkit) and pseudo-label quality of a run, base vs novel."""
    from hqov3d.evaluation.report import evaluate as run_evaluate

    ds = _open(data, fmt, version, split, sweeps, data_root, box_convention, nonfinite)
    if classes is None:
        summary = pred / "summary.json"
        if not summary.is_file():
            raise typer.BadParameter("give --classes (the predictions carry no summary.json)")
        cls = json.loads(summary.read_text()).get("config", {}).get("classes")
        if not cls:
            raise typer.BadParameter(f"{summary} names no classes; give --classes")
    else:
        cls = classes.split(",")
    report = run_evaluate(ds, pred, list(cls), out, base.split(",") if base else None,
                          novel.split(",") if novel else None, split, min_points, camera_view=not all_gt)
    for name, s in report["detection"]["subsets"].items():
        q = report["quality"]["subsets"][name]
        typer.echo(f"{name:<6} mAP {s['mAP']:.3f}  NDS {s['NDS']:.3f}  |  mean BEV IoU {q['mean_bev_iou']:.3f}  "
                   f"recall BEV@0.5 {q['recall_bev@0.5']:.3f}  recall 3D@0.5 {q['recall_3d@0.5']:.3f}  "
                   f"({q['gt']} GT, {q['pred']} pred)")
    typer.echo(f"report: {out / 'report.md'}")


@app.command()
def compare(
    runs: Annotated[list[str], typer.Argument(help="NAME=EVALUATION_DIR pairs (folders written by evaluate).")],
    subset: Annotated[str, typer.Option(help="all, base or novel.")] = "novel",
) -> None:
    """Print evaluations side by side, shaped like the paper's tables (AP per class, mAP, NDS, box quality)."""
    from hqov3d.evaluation.report import comparison_table

    pairs = []
    for item in runs:
        name, sep, folder = item.partition("=")
        if not sep:
            raise typer.BadParameter(f"expected NAME=EVALUATION_DIR, got {item!r}")
        pairs.append((name, json.loads((Path(folder) / "metrics.json").read_text())))
    typer.echo(comparison_table(pairs, subset))


def main() -> None:
    from hqov3d.classes import UnknownClassError
    from hqov3d.config import ConfigError

    try:
        app()
    except (DataError, UnknownClassError, ConfigError) as exc:
        log.error("%s", exc)
        sys.exit(2)


if __name__ == "__main__":
    main()
