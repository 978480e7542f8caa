"""Commands on datasets: ``synth``, ``synth-stats``, ``info``, ``show``."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.cli.app import app
from hqov3d.cli.options import DATA_HELP, ConfigOpt, SetOpt, command_values, dataset_spec, part, with_data_options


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
    from hqov3d.files import write_atomic
    from hqov3d.pipeline.synth import SynthConfig, generate_world

    values = command_values("synth", config, set_, scenes=scenes, seed=seed, samples_per_scene=samples_per_scene,
                            sweeps_per_sample=sweeps_per_sample, workers=workers)
    cfg = part(SynthConfig, values)
    summary = generate_world(out, cfg)
    write_atomic(Path(out) / "synth_summary.json", json.dumps(summary.to_json(), indent=1))
    fps = summary.frames_per_second
    typer.echo(f"wrote {summary.frames} frames in {summary.scenes} scenes to {out} "
               f"(version {summary.version}, splits {', '.join(summary.splits)}); "
               f"{summary.points_per_frame['mean']:.0f} points/frame"
               + (f", {fps:.2f} frames/s with {cfg.workers} worker(s)" if fps else " (all scenes were already there)"))


@app.command("synth-stats")
def synth_stats(
    infos_dir: Annotated[Path, typer.Argument(help="Folder with nuscenes_infos_val.pkl and "
                                                   "nuscenes_dbinfos_train.pkl.")],
    out: Annotated[Path, typer.Option("--out", help="Where to write the statistics JSON.")],
) -> None:
    """Derive the synthetic world's statistics table from real nuScenes v1.0-mini annotations (nothing to
    configure: it reads two files)."""
    from hqov3d.synth.stats import derive_stats

    stats = derive_stats(infos_dir / "nuscenes_infos_val.pkl", infos_dir / "nuscenes_dbinfos_train.pkl")
    out.write_text(json.dumps(stats, indent=1))
    typer.echo(f"wrote statistics of {stats['boxes']} boxes in {stats['frames']} frames to {out}")


@app.command()
@with_data_options
def info(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """What loads from a dataset: frames, cameras, classes, box counts."""
    ds = dataset_spec(data, command_values("info", config, set_, data=data_flags)).open()
    typer.echo("\n".join(ds.summary().lines()))


@app.command()
@with_data_options
def show(
    data: Annotated[Path, typer.Argument(help=DATA_HELP)],
    out: Annotated[Path, typer.Option("--out", help="Folder for the PNGs.")],
    frame: Annotated[str, typer.Option("--frame", help="Frame id / sample token, or an index.")] = "0",
    predictions: Annotated[Optional[Path], typer.Option(help="A propose/refine output folder or a nuScenes results "
                                                             "JSON to overlay (dashed in BEV, white in cameras).")
                           ] = None,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """Bird's-eye view and camera pictures of one frame with its boxes (and predictions)."""
    from hqov3d.viz import load_predictions, render_frame

    ds = dataset_spec(data, command_values("show", config, set_, data=data_flags)).open()
    fr = ds.load_frame(ds.resolve_frame_id(frame))
    boxes, names = load_predictions(predictions, fr.frame_id, ds) if predictions else (None, None)
    for path in render_frame(fr, out, boxes, names):
        typer.echo(str(path))
