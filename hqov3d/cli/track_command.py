"""``hqov3d track``: track-level pseudo-labels from a propose/refine run (``propose --temporal`` runs the same)."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.cli.app import app, fail_if_nothing_worked
from hqov3d.cli.options import (
    BackendOpt,
    ConfigOpt,
    OverwriteOpt,
    RayAddressOpt,
    SetOpt,
    WorkersOpt,
    command_values,
    dataset_spec,
    part,
    with_data_options,
)


def tracking_config(config: Path | None, sets: list[str] | None, checkpoint: Path | None = None,
                    fill_gaps: bool | None = None, data_flags: dict | None = None, run: dict | None = None):
    """The ``track`` table of a config file <- ``--set`` <- the flags: (TrackingConfig, the table's values)."""
    from hqov3d.pipeline.track import TrackingConfig

    values = command_values("track", config, sets, checkpoint=checkpoint and str(checkpoint),
                            track={"fill_gaps": fill_gaps}, data=data_flags, run=run)
    return part(TrackingConfig, values), values


def report(summary, out: Path) -> None:
    """The command's line for a track :class:`~hqov3d.data.run_summary.RunSummary`; exit 1 when every frame failed
    (:func:`fail_if_nothing_worked`)."""
    fail_if_nothing_worked(summary, "track")
    typer.echo(f"{summary.tracks} tracks over {summary.sequences} sequences, {summary.proposals} boxes in "
               f"{summary.ok_frames}/{summary.frames} frames -> {out} "
               f"({summary.mean_ms_per_frame.get('tracking', 0.0):.0f} ms/frame tracking + reselection"
               + (f"; {summary.frames - summary.tracked_now} frames done before" if summary.frames !=
                  summary.tracked_now else "") + ")")


@app.command()
@with_data_options
def track(
    proposals: Annotated[Path, typer.Argument(help="A propose/refine output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the proposals are for (its poses and points).")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (resumable; the layout of propose's).")],
    checkpoint: Annotated[Optional[Path], typer.Option(help="A denoiser checkpoint: ACA refines the tracked "
                                                            "boxes.")] = None,
    fill_gaps: Annotated[Optional[bool], typer.Option("--fill-gaps", help="Interpolated boxes, scored lower, for "
                                                                         "frames a track was missed in.",
                                                      show_default=False)] = None,
    workers: WorkersOpt = None, backend: BackendOpt = None, address: RayAddressOpt = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """One object, one box: proposals tracked across each sequence, each track reselected on all its points."""
    from hqov3d.pipeline.runner import RunOptions
    from hqov3d.pipeline.track import run_track

    cfg, values = tracking_config(config, set_, checkpoint, fill_gaps, data_flags,
                                  {"workers": workers, "backend": backend, "address": address})
    summary = run_track(proposals, dataset_spec(data, values), out, cfg, part(RunOptions, values, "run"),
                        overwrite=overwrite)
    report(summary, out)
