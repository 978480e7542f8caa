"""``hqov3d review``: a browser page to look at a run's pseudo-labels and accept, reject or fix them."""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from hqov3d.cli.app import app
from hqov3d.cli.options import ConfigOpt, OverwriteOpt, SetOpt, command_values, dataset_spec, part, with_data_options


@app.command()
@with_data_options
def review(
    run: Annotated[Path, typer.Argument(help="A propose/refine output folder.")],
    data: Annotated[Path, typer.Option("--data", help="The dataset the run is for.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the page (index.html opens from disk; resumable).")],
    serve: Annotated[bool, typer.Option("--serve", help="Then serve the page on 127.0.0.1 and save decisions to "
                                                        "OUT/decisions.json (Ctrl-C stops).")] = False,
    port: Annotated[int, typer.Option("--port", min=0, max=65535, help="Port for --serve.")] = 8765,
    limit: Annotated[Optional[int], typer.Option(min=1, help="Only the first N frames.")] = None,
    image_width: Annotated[Optional[int], typer.Option(help="Camera images downscaled to this width "
                                                            "(default 800).")] = None,
    overwrite: OverwriteOpt = False,
    config: ConfigOpt = None, set_: SetOpt = None, data_flags: dict | None = None,
) -> None:
    """Build a review page of a run (bird's-eye view, cameras, provenance; accept / reject / edit; decisions JSON for
    export --decisions and evaluate --decisions)."""
    from hqov3d.pipeline.review import ReviewConfig, build_review

    values = command_values("review", config, set_, limit=limit, image_width=image_width, data=data_flags)
    cfg, spec = part(ReviewConfig, values), dataset_spec(data, values)
    summary = build_review(run, spec, out, cfg, overwrite=overwrite)
    typer.echo(f"review page of {summary.frames} frames ({summary.written} written"
               + (", resumed" if summary.resumed else "") + f") -> {out / 'index.html'}")
    if summary.decisions_kept_as:
        typer.echo(f"{out / 'decisions.json'} did not fit this run: kept as {summary.decisions_kept_as}")
    if serve:
        from hqov3d.review.server import make_server

        server = make_server(out, run, port)
        host, bound = server.server_address[:2]
        typer.echo(f"serving http://{host}:{bound}/index.html (decisions -> {out / 'decisions.json'}; Ctrl-C stops)")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.server_close()
