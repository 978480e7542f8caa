"""A run the size of a real dataset: ~1,000 synthetic frames through the CLI, end to end.

    nice -n 19 .venv/bin/python bench/scale_run.py [--frames 1000] [--work DIR] [--skip-ray] [--keep]
                                                   [--frame-ms 742.5] [--cores 16] [--machines 8]

Every step is a ``python -m hqov3d.cli`` process (start and imports count, as in a user's run): ``synth`` (scenes of
20 keyframes, no extra sweeps, all in ``synth_val``; a world already in ``--work`` is reused), ``propose --seeker
gt2d --method imcv`` with 1 worker, 2 workers and ``--backend ray --workers 2`` (a local Ray instance), ``track`` and
``export --to mmdet3d`` of the 1-worker run. Measured: wall time, frames/s, peak RSS of each command's process tree
(:mod:`scale_memory`), also per quarter of the frames (record files in ``OUT/frames``), disk bytes per frame, and
resume: ``propose`` stopped (SIGKILL, then SIGINT) at half-way and rerun, its records compared with the
uninterrupted run's. Then an estimate for nuScenes trainval from ``--frame-ms`` (default: BENCHMARKS.md's growth
table, 10 sweeps), the measured overhead per frame and the measured parallel efficiency. Writes
bench/results/scale_run.json; the work folder (temporary unless ``--work``) is emptied unless ``--keep``.
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import math
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scale_memory import TreeMemory, frame_counter, ignores, wait_for  # bench/ is on the path as a script's folder

from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.data.run_summary import read_run_summary
from hqov3d.evaluation.tables import fmt
from hqov3d.pipeline.synth import SynthSummary

REPO = Path(__file__).resolve().parent.parent
SAMPLES_PER_SCENE = 20
TRAINVAL_KEYFRAMES = 28130
FRAME_MS_DEFAULT = 742.5  # BENCHMARKS.md "Speed", growth table: propose on a 10-sweep synthetic frame, ms


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "hqov3d.cli", *args]


class Runner:
    """Starts CLI commands as subprocesses in the work folder, logs each, and measures its wall time and memory."""

    def __init__(self, work: Path) -> None:
        self.work, self.logs = work, work / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        # the worktree's package, whatever the venv has installed; one BLAS thread per process as workers use
        self.env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}

    def start(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "ab")  # noqa: SIM115 - closed with the process in finish()
        return subprocess.Popen(cmd, cwd=self.work, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)  # its own group: a signal reaches its workers too

    def finish(self, name: str, proc: subprocess.Popen, check: bool = True) -> int:
        rc = proc.wait()
        proc.stdout and proc.stdout.close()
        if check and rc != 0:
            tail = (self.logs / f"{name}.log").read_text(errors="replace")[-2000:]
            raise SystemExit(f"{name} failed (exit {rc}):\n{tail}")
        return rc

    def timed(self, name: str, cmd: list[str], out: Path | None = None, total: int = 0) -> dict:
        """Run ``cmd`` to its end: wall seconds and, sampled over the whole tree, memory."""
        started = time.perf_counter()
        proc = self.start(name, cmd)
        memory = TreeMemory(proc.pid, frame_counter(out) if out else (lambda: 0), total).start()
        self.finish(name, proc)
        return {"command": " ".join(cmd[1:]), "wall_s": time.perf_counter() - started, "memory": memory.stop()}


def disk_bytes(path: Path) -> dict:
    """Bytes on disk (allocated blocks) and apparent bytes of a file or folder, and its file count."""
    files = [path] if path.is_file() else [p for p in path.rglob("*") if p.is_file()]
    stats = [p.stat() for p in files]
    return {"on_disk": sum(s.st_blocks * 512 for s in stats), "apparent": sum(s.st_size for s in stats),
            "files": len(files)}


def same_records(a: Path, b: Path) -> dict:
    """Whether two run folders hold the same frames, statuses, classes and boxes (exactly equal)."""
    ra, rb = read_records(a), read_records(b)
    differ = [f for f in ra if f not in rb or ra[f].status != rb[f].status or ra[f].names != rb[f].names
              or not np.array_equal(ra[f].boxes, rb[f].boxes)]
    return {"frames": len(ra), "frames_other": len(rb), "differing": len(differ) + len(set(rb) - set(ra)),
            "identical": not differ and set(ra) == set(rb)}


def propose_row(runner: Runner, name: str, cmd: list[str], out: Path, frames: int) -> dict:
    row = runner.timed(name, cmd, out, frames)
    summary = read_run_summary(out)
    row.update(frames=summary.frames, processed=summary.processed, failed=len(summary.failed),
               frames_per_second=frames / row["wall_s"], summary_frames_per_second=summary.frames_per_second,
               frame_ms=summary.mean_ms_per_frame.get("total"), sizing_s=summary.sizing_seconds,
               disk=disk_bytes(out))
    return row


def interrupted(runner: Runner, name: str, cmd: list[str], out: Path, frames: int, sig: signal.Signals,
                reference: Path) -> dict:
    """``cmd`` stopped by ``sig`` (to its process group) once half the frames are done, then rerun to its end."""
    count = frame_counter(out)
    started = time.perf_counter()
    proc = runner.start(name + "-first", cmd)
    wait_for(lambda: count() >= frames // 2 or proc.poll() is not None, timeout=7200)
    at_signal, signalled = count(), time.perf_counter()
    ignored = proc.poll() is None and ignores(proc.pid, sig)
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
    rc = runner.finish(name + "-first", proc, check=False)
    first = {"wall_s": signalled - started, "frames_at_signal": at_signal, "exit_code": rc, "ignored": ignored,
             "exit_s_after_signal": time.perf_counter() - signalled, "frames_after_exit": count()}
    second = runner.timed(name + "-rerun", cmd, out, frames)
    summary = read_run_summary(out)
    second.update(processed=summary.processed, summary_wall_s=summary.wall_seconds, failed=len(summary.failed))
    return {"signal": sig.name, "first": first, "rerun": second, "records": same_records(reference, out)}


def plan(frames: int) -> tuple[int, int]:
    """(scenes, keyframes per scene) for about ``frames`` frames."""
    return math.ceil(frames / min(SAMPLES_PER_SCENE, frames)), min(SAMPLES_PER_SCENE, frames)


def estimate(res: dict, frame_ms: float, cores: int, machines: int) -> dict:
    """nuScenes trainval hours from the measured per-frame costs; see render_scale for the assumptions."""
    p, one = res["propose"], res["propose"]["1 worker"]
    overhead_ms = 1000 * one["wall_s"] / one["frames"] - one["frame_ms"]  # start, imports, sizing, writing
    eff_local = p["2 workers"]["frames_per_second"] / (2 * one["frames_per_second"])
    ray = p.get("ray, 2 workers")
    eff_ray = ray["frames_per_second"] / (2 * one["frames_per_second"]) if ray and "wall_s" in ray else None
    track_s = res["track"]["wall_s"] / res["track"]["frames"]
    export_s = res["export"]["wall_s"] / res["export"]["frames"]
    parallel_s = (frame_ms + overhead_ms) / 1000 + track_s  # core-seconds per frame that spread over workers

    def hours(n_cores: int, eff: float | None) -> float | None:
        return None if eff is None else TRAINVAL_KEYFRAMES * (parallel_s / (n_cores * eff) + export_s) / 3600

    return {"keyframes": TRAINVAL_KEYFRAMES, "frame_ms": frame_ms, "overhead_ms_per_frame": overhead_ms,
            "track_s_per_frame": track_s, "export_s_per_frame": export_s, "efficiency_local_2": eff_local,
            "efficiency_ray_2": eff_ray, "core_hours": TRAINVAL_KEYFRAMES * parallel_s / 3600, "cores": cores,
            "machines": machines, "hours_one_machine": hours(cores, eff_local),
            "hours_ray_cluster": hours(cores * machines, eff_ray)}


def run_scale(frames: int = 1000, work: Path | None = None, skip_ray: bool = False, keep: bool = False,
              frame_ms: float = FRAME_MS_DEFAULT, cores: int = 16, machines: int = 8) -> dict:
    """Run the whole measurement in ``work`` (a temporary folder when None; never the repository)."""
    tmp = None if work else tempfile.mkdtemp(prefix="hqov3d-scale-")
    work = Path(work or tmp).resolve()
    if work == REPO or REPO in work.parents:
        raise SystemExit(f"--work must be outside the repository ({REPO})")
    # Ctrl-C as in a terminal: a shell's background job (nohup ... &) ignores SIGINT and passes that on to every
    # process it starts; a Python handler is reset to the default in a child, so the CLI gets KeyboardInterrupt
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for stale in (p for p in work.glob("*") if p.name != "world"):  # an earlier run's folders would only resume
        shutil.rmtree(stale)
    runner, world = Runner(work), work / "world"
    scenes, per_scene = plan(frames)
    res: dict = {"frames_asked": frames, "work": str(work), "propose": {}}
    try:
        row = runner.timed("synth", cli("synth", "--out", str(world), "--scenes", str(scenes), "--samples-per-scene",
                                        str(per_scene), "--seed", "0", "--workers", "2", "--sweeps-per-sample", "0",
                                        "--set", "val_fraction=1.0"))
        synth = SynthSummary(**json.loads((world / "synth_summary.json").read_text()))
        n = len(DatasetSpec(str(world), split="synth_val").open().frame_ids())
        res.update(frames=n, synth={**row, "frames": synth.frames, "generated_now": synth.generated_frames,
                                    "scenes": scenes, "per_scene": per_scene, "disk": disk_bytes(world)})
        base = ("propose", str(world), "--split", "synth_val", "--seeker", "gt2d", "--method", "imcv")
        variants = {"1 worker": ("--workers", "1"), "2 workers": ("--workers", "2"),
                    "ray, 2 workers": ("--backend", "ray", "--workers", "2")}
        for label, extra in variants.items():
            out = work / f"propose-{label.replace(' ', '').replace(',', '-')}"
            if "ray" in label and (skip_ray or importlib.util.find_spec("ray") is None):
                res["propose"][label] = {"not_run": "--skip-ray" if skip_ray else "ray is not importable"}
                continue
            res["propose"][label] = propose_row(runner, out.name, cli(*base, *extra, "--out", str(out)), out, n)
        reference = work / "propose-1worker"
        res["resume"] = [interrupted(runner, f"resume-{sig.name}", cli(*base, "--workers", "1", "--out",
                                     str(work / f"resume-{sig.name}")), work / f"resume-{sig.name}", n, sig,
                                     reference) for sig in (signal.SIGKILL, signal.SIGINT)]
        tracked = work / "track"
        row = runner.timed("track", cli("track", str(reference), "--data", str(world), "--split", "synth_val",
                                        "--out", str(tracked)), tracked, n)
        summary = read_run_summary(tracked)
        res["track"] = {**row, "frames": summary.frames, "tracks": summary.tracks, "sequences": summary.sequences,
                        "frames_per_second": summary.frames / row["wall_s"], "disk": disk_bytes(tracked)}
        infos = work / "export" / "nuscenes_infos_pseudo.pkl"
        row = runner.timed("export", cli("export", str(reference), "--data", str(world), "--split", "synth_val",
                                         "--to", "mmdet3d", "--out", str(infos)))
        res["export"] = {**row, "frames": n, "frames_per_second": n / row["wall_s"], "disk": disk_bytes(infos)}
        res["estimate"] = estimate(res, frame_ms, cores, machines)
    finally:
        if not keep:  # a given --work folder stays, emptied
            for path in [work] if tmp else list(work.iterdir()):
                shutil.rmtree(path, ignore_errors=True)
    return res


def _mb(row: dict) -> str:
    return fmt(row["memory"]["peak_mb"], 0)


def _quarters(row: dict) -> str:
    return " / ".join(fmt(q["peak_mb"], 0) if q["peak_mb"] is not None else "-" for q in row["memory"]["quarters"])


def _per_frame_kb(row: dict, frames: int) -> str:
    return fmt(row["disk"]["on_disk"] / frames / 1024, 1)


def render_scale(res: dict) -> str:
    """The markdown tables of a :func:`run_scale` result."""
    n, s = res["frames"], res["synth"]
    L = ["## A run the size of a real dataset", "",
         f"`python bench/scale_run.py --frames {res['frames_asked']}`: {n} synthetic keyframes ({s['scenes']} scenes "
         f"x {s['per_scene']}), each step a `python -m hqov3d.cli` process (start and imports included), GT2D boxes, "
         "the novel four classes. Memory: the summed RSS of the command's process tree (workers and Ray's "
         "processes included; shared pages count in each), sampled every 0.2 s; its peak over the run and within "
         "each quarter of the frames (record files written). Disk: bytes allocated per frame.", "",
         "| step | wall s | frames/s | ms/frame in-frame | peak RSS MB | peak RSS MB by quarter | processes | "
         "disk KB/frame |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    made = fmt(s["generated_now"] / s["wall_s"], 2) if s["generated_now"] else "(world reused)"
    L.append(f"| synth ({s['generated_now']} frames generated now, 2 workers) | {fmt(s['wall_s'], 1)} | {made} | | "
             f"{_mb(s)} | | {s['memory']['max_processes']} | "
             f"{_per_frame_kb(s, s['frames'])} |")
    for label, r in res["propose"].items():
        if "not_run" in r:
            L.append(f"| propose, {label} | not run: {r['not_run']} | | | | | | |")
            continue
        L.append(f"| propose, {label} | {fmt(r['wall_s'], 1)} | {fmt(r['frames_per_second'], 2)} | "
                 f"{fmt(r['frame_ms'], 1)} | {_mb(r)} | {_quarters(r)} | {r['memory']['max_processes']} | "
                 f"{_per_frame_kb(r, n)} |")
    t, e = res["track"], res["export"]
    L.append(f"| track ({t['sequences']} sequences, {t['tracks']} tracks) | {fmt(t['wall_s'], 1)} | "
             f"{fmt(t['frames_per_second'], 2)} | | {_mb(t)} | {_quarters(t)} | {t['memory']['max_processes']} | "
             f"{_per_frame_kb(t, n)} |")
    L.append(f"| export --to mmdet3d | {fmt(e['wall_s'], 1)} | {fmt(e['frames_per_second'], 2)} | | {_mb(e)} | | "
             f"{e['memory']['max_processes']} | {_per_frame_kb(e, n)} |")
    L += ["", "Resume: `propose` (1 worker) stopped when half the frames were done, then the same command again:", "",
          "| signal | s to the signal | frames done at it | exit code | s to exit | frames kept | rerun: frames run | "
          "rerun wall s | records equal to the uninterrupted run's |", "|" + " --- |" * 9]
    for r in res["resume"]:
        f, sec, rec = r["first"], r["rerun"], r["records"]
        sig = r["signal"] + (" (ignored by the process)" if f["ignored"] else "")
        L.append(f"| {sig} | {fmt(f['wall_s'], 1)} | {f['frames_at_signal']} | {f['exit_code']} | "
                 f"{fmt(f['exit_s_after_signal'], 2)} | {f['frames_after_exit']} | {sec['processed']} | "
                 f"{fmt(sec['wall_s'], 1)} | "
                 f"{'yes' if rec['identical'] else 'no'} ({rec['frames_other']} frames, {rec['differing']} differ) |")
    x = res["estimate"]
    eff_ray = "not measured" if x["efficiency_ray_2"] is None else f"{x['efficiency_ray_2']:.2f}"
    ray_h = "-" if x["hours_ray_cluster"] is None else f"{x['hours_ray_cluster']:.2f} h"
    L += ["", f"Estimate for nuScenes trainval ({x['keyframes']:,} keyframes, 10 sweeps merged, GT2D boxes, no "
          f"refine, 2D detector excluded): {fmt(x['frame_ms'], 1)} ms per 10-sweep frame (`--frame-ms`) + "
          f"{fmt(x['overhead_ms_per_frame'], 1)} ms per frame this run spent outside the frames' own timings (1 "
          f"worker: process start, imports, size measurement, writing; fixed costs spread over this run's {n} frames) "
          f"+ {fmt(1000 * x['track_s_per_frame'], 1)} ms `track` = "
          f"{x['core_hours']:.1f} core-hours, spread at the parallel efficiency measured here (2 workers: "
          f"{x['efficiency_local_2']:.2f}; Ray on 2 CPUs: {eff_ray}), plus `export` in one process "
          f"({fmt(1000 * x['export_s_per_frame'], 1)} ms per frame): {x['hours_one_machine']:.2f} h on one "
          f"{x['cores']}-core machine, {ray_h} on {x['machines']} such machines (`--backend ray`). Assumed: the "
          "2-worker efficiency holds at every core count (this 2-core machine cannot say otherwise); `track`'s and "
          "the overhead's per-frame costs are the synthetic frame's.", ""]
    return "\n".join(L)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--work", type=Path, default=None, help="work folder outside the repository (default: temporary)")
    ap.add_argument("--skip-ray", action="store_true")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument("--frame-ms", type=float, default=FRAME_MS_DEFAULT,
                    help="ms per real 10-sweep nuScenes frame (default: BENCHMARKS.md's growth table, 10 sweeps)")
    ap.add_argument("--cores", type=int, default=16)
    ap.add_argument("--machines", type=int, default=8)
    ap.add_argument("--json", type=Path, default=REPO / "bench" / "results" / "scale_run.json")
    args = ap.parse_args()
    res = run_scale(args.frames, args.work, args.skip_ray, args.keep, args.frame_ms, args.cores, args.machines)
    res.update(date=datetime.datetime.now().isoformat(timespec="seconds"), command=" ".join(sys.argv),
               machine={"node": platform.node(), "cpus": os.cpu_count(), "python": platform.python_version(),
                        "platform": platform.platform(), "load_average": os.getloadavg()})
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=1))
    print(render_scale(res))


if __name__ == "__main__":
    main()
