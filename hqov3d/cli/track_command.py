"""``hqov3d track``: track-level pseudo-labels from a propose/refine run (``propose --temporal`` runs the same)."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.cli.app import app, fail_if_nothing_worked
from hqov3d.cli.options import (
    ConfigOpt,
    OverwriteOpt,
    SetOpt,
    WorkersOpt,
    command_values,
    dataset_spec,
    part,
    with_data_options,
)


def tracking_config(config: Path | None, sets: list[str] | None, checkpoint: Path | None = None,
                    fill_gaps: bool | None = None, data_flags: dict | None = None):
    """The ``track`` table of a config file <- ``--set`` <- the flags: (TrackingConfig, the table's values)."""
    from hqov3d.pipeline.track import TrackingConfig

    values = command_values("track", config, sets, checkpoint=checkpoint and str(checkpoint),
                            track={"fill_gaps": fill_gaps}, data=data_flags)
    return part(TrackingConfig, values), values


def report(summary: dict, out: Path) -> None:
    """The command's line; exit 1 when every frame failed (:func:`fail_if_nothing_worked`)."""
    fail_if_nothing_worked(summary, "track")
    t = summary["tracking_ms_per_frame"]
    typer.echo(f"{summary['tracks']} tracks over {summary['sequences']} sequences, {summary['proposals']} boxes in "
               f"{summary['frames'] - len(summary['failed'])}/{summary['frames']} frames -> {out} "
               f"({t['tracking']:.0f} ms/frame tracking + reselection"
               + (f"; {summary['frames'] - summary['tracked_now']} frames done before" if summary["frames"] !=
                  summary["tracked_now"] else "") + ")")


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
    workers: WorkersOpt = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """One object, one box: proposals tracked across each sequence, each track reselected on all its points."""
    from hqov3d.pipeline.track import run_track

    cfg, values = tracking_config(config, set_, checkpoint, fill_gaps, data_flags)
    summary = run_track(proposals, dataset_spec(data, values), out, cfg, overwrite=overwrite, workers=workers or 1)
    report(summary, out)
