"""How many key presses it takes to review the shared Argoverse log's tracks, with and without track-level
decisions: both played key by key on the review page in headless Chromium, and both checked.

    .venv/bin/python bench/review_keys.py [--shared ../shared] [--iou 0.5 0.7] [--json bench/results/review_keys.json]
                                          [--screenshot docs/review_tracks.png]

The log's 20 sweeps are proposed with GT2D for its six classes and tracked (``hqov3d track``); the page is the one
``hqov3d review`` builds. The reviewer's verdict on a box is the ground truth's: accept where its BEV IoU with a
ground-truth box of its class is at least ``--iou`` (each value given is played: 0.5 and 0.7), else reject. Two ways
to give every box its verdict:

* **per box** (``m`` once: keys decide one box): in each frame select and reject (``r``) each box to reject, accept
  the rest (``A``), next frame (``n``);
* **per track** (the page's default on a tracked run): in each frame, for each box the page does not show with its
  verdict yet: a box whose track has no decision decides the whole track by the majority verdict of the track's
  boxes (ties: accept); a box that still differs from its verdict is decided alone (``m``, the key, ``m``), as is an
  untracked box to reject; then ``A`` where boxes are left undecided, ``n``.

Each ends with the page's decisions file, read back by ``parse_decisions`` and checked box by box: every box's
decision (its own or its track's) is its verdict. Selecting counts: the fewest presses of ``j`` (next box), ``k``
(previous) and ``J`` (next box without a decision) that reach a box.
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from review_speed import CHROMIUM_ARGS, READY, find_chromium  # bench/ is on the path as a script's folder

from hqov3d.data import DatasetSpec
from hqov3d.data.records import read_records
from hqov3d.geometry.iou import bev_iou
from hqov3d.pipeline.propose import ProposeConfig, run_propose
from hqov3d.pipeline.review import build_review
from hqov3d.pipeline.track import run_track
from hqov3d.review.decisions import parse_decisions, run_identity, track_of

ARGOVERSE = ("VEHICLE", "LARGE_VEHICLE", "PEDESTRIAN", "BICYCLIST", "MOTORCYCLE", "ON_ROAD_OBSTACLE")


def verdicts(spec: DatasetSpec, run: Path, iou: float) -> dict[str, list[str]]:
    """Frame id -> per proposal of the run's record "accept" (BEV IoU >= ``iou`` with a GT box of its class) or
    "reject"."""
    ds, out = spec.open(), {}
    for fid, rec in read_records(run).items():
        ann = ds.annotations(fid)
        names = np.array(ann.names)
        row = []
        for p in rec.proposals:
            gt = ann.boxes[names == p.name] if len(names) else np.zeros((0, 7))
            best = float(bev_iou(p.box[None], gt).max()) if len(gt) else 0.0
            row.append("accept" if best >= iou else "reject")
        out[fid] = row
    return out


def shortest_keys(start: int, goal: int, undecided: list[bool]) -> list[str]:
    """The fewest presses of j, k and J (the page's next undecided box, cyclic; none: it stays) from box ``start``
    to box ``goal`` of a frame whose boxes are ``undecided`` or not (breadth first; j before k before J on ties)."""
    n = len(undecided)

    def jump(i: int) -> int:
        return next(((i + s) % n for s in range(1, n + 1) if undecided[(i + s) % n]), i)

    came: dict[int, tuple[int, str] | None] = {start: None}
    frontier = [start]
    while goal not in came:
        nxt = []
        for i in frontier:
            for key, j in (("j", (i + 1) % n), ("k", (i - 1) % n), ("J", jump(i))):
                if j not in came:
                    came[j] = (i, key)
                    nxt.append(j)
        frontier = nxt
    keys, at = [], goal
    while came[at] is not None:
        at, key = came[at]
        keys.append(key)
    return keys[::-1]


class Player:
    """Presses keys on the page and counts them."""

    def __init__(self, page) -> None:
        self.page, self.presses = page, Counter()

    def state(self) -> dict:
        return self.page.evaluate("window.__review.state()")

    def press(self, key: str) -> None:
        self.presses[key] += 1
        if key in ("n", "ArrowRight"):
            before = self.page.evaluate("document.body.dataset.frame")
            self.page.keyboard.press(key)
            self.page.wait_for_function(f"{READY} && document.body.dataset.frame !== {json.dumps(before)}",
                                        timeout=20000)
        else:
            self.page.keyboard.press(key)

    def select(self, i: int) -> None:
        """Select box ``i`` with the fewest presses of j (next), k (previous) and J (next undecided)."""
        st = self.state()
        for key in shortest_keys(st["sel"], i, [s is None for s in st["shown"]]):
            self.press(key)

    @property
    def total(self) -> int:
        return sum(self.presses.values())


def per_box(player: Player, order: list[str], want: dict[str, list[str]], tracked: bool) -> None:
    if tracked:
        player.press("m")  # keys decide one box
    for k, fid in enumerate(order):
        for i, verdict in enumerate(want[fid]):
            if verdict == "reject":
                player.select(i)
                player.press("r")
        if "accept" in want[fid]:
            player.press("A")
        if k + 1 < len(order):
            player.press("n")


def per_track(player: Player, order: list[str], want: dict[str, list[str]], track_ids: dict[str, list]) -> None:
    votes: dict[str, Counter] = {}
    for fid in order:
        for tid, verdict in zip(track_ids[fid], want[fid]):
            if tid is not None:
                votes.setdefault(tid, Counter())[verdict] += 1
    majority = {t: "reject" if c["reject"] > c["accept"] else "accept" for t, c in votes.items()}
    decided: set[str] = set()
    for k, fid in enumerate(order):
        for i, verdict in enumerate(want[fid]):
            shown, tid = player.state()["shown"][i], track_ids[fid][i]
            if shown == verdict:
                continue
            if tid is not None and tid not in decided:
                player.select(i)
                player.press("a" if majority[tid] == "accept" else "r")
                decided.add(tid)
                if player.state()["shown"][i] == verdict:
                    continue
            if tid is not None:
                player.select(i)
                for key in ("m", "a" if verdict == "accept" else "r", "m"):
                    player.press(key)
            elif verdict == "reject":
                player.select(i)
                player.press("r")
        if None in player.state()["shown"]:
            player.press("A")
        if k + 1 < len(order):
            player.press("n")


def check(decisions: dict, run: Path, want: dict[str, list[str]]) -> int:
    """Boxes whose decision (own or track's) is not their verdict (0: the play is right)."""
    records = read_records(run)
    fp, classes = run_identity(run)
    dec = parse_decisions(decisions, records, classes, fp, "the page's decisions")
    wrong = 0
    for fid, rec in records.items():
        for i, p in enumerate(rec.proposals):
            d, _ = dec.of(fid, i, p)
            wrong += d is None or d.action != want[fid][i]
    return wrong


def picture(player: Player, run: Path, fid: str, path: Path) -> None:
    """A PNG of the page on the last sweep: the tracked box with the most points selected, the view zoomed on it."""
    rec = read_records(run)[fid]

    def points(i: int) -> int:  # the box as proposed (the index's points column)
        ev = rec.proposals[i].evidence
        return (ev.points_in_box if ev is not None else None) or 0

    tracked = [i for i, p in enumerate(rec.proposals) if track_of(p) is not None] or list(range(len(rec.proposals)))
    best = max(tracked, key=lambda i: (points(i), -i))
    player.select(best)
    box = rec.proposals[best].box
    player.page.mouse.move(*player.page.evaluate(f"window.__review.screenOf({box[0]}, {box[1]})"))
    for _ in range(2):
        player.page.mouse.wheel(0, -400)
    path.parent.mkdir(parents=True, exist_ok=True)
    player.page.screenshot(path=str(path))


def play(exe: str, page_dir: Path, run: Path, want: dict[str, list[str]], order: list[str],
         track_ids: dict[str, list], tracked: bool, screenshot: Path | None = None) -> dict:
    from playwright.sync_api import sync_playwright

    out = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            for name in ("per box", "per track"):
                context = browser.new_context(viewport={"width": 1500, "height": 950})  # its own localStorage
                page = context.new_page()
                page.goto((page_dir / "index.html").as_uri())
                page.wait_for_function(READY, timeout=60000)
                player, t = Player(page), time.perf_counter()
                if name == "per box":
                    per_box(player, order, want, tracked)
                else:
                    per_track(player, order, want, track_ids)
                decisions = page.evaluate("window.__review.decisions()")
                if screenshot is not None and name == "per track":
                    picture(player, run, order[-1], screenshot)
                out[name] = {"presses": player.total, "by_key": dict(sorted(player.presses.items())),
                             "wrong_boxes": check(decisions, run, want), "track_decisions": len(decisions["tracks"]),
                             "box_decisions": sum(len(v) for v in decisions["decisions"].values()),
                             "play_s": round(time.perf_counter() - t, 1)}
                context.close()
        finally:
            browser.close()
    return out


def run_keys(shared: Path, work: Path, exe: str, ious: tuple[float, ...] = (0.5, 0.7),
             screenshot: Path | None = None) -> dict:
    """Build the Argoverse log's tracked run and page in ``work`` and play both ways on it, for each verdict bar."""
    argo = shared / "data" / "argoverse1" / "sample_log"
    if not argo.is_dir():
        raise SystemExit(f"no Argoverse log at {argo} (pass --shared)")
    spec = DatasetSpec(str(argo))
    run_propose(spec, ProposeConfig(classes=ARGOVERSE), work / "propose", progress=False)
    run_track(work / "propose", spec, work / "track", progress=False)
    build_review(work / "track", spec, work / "page", progress=False)
    index = json.loads((work / "page" / "index.js").read_text().split("=", 1)[1].rstrip().rstrip(";"))
    if not all(e["ok"] for e in index["frames"]):
        raise SystemExit("a frame of the Argoverse run failed: "
                         + "; ".join(e.get("error", "") for e in index["frames"] if not e["ok"]))
    order = [e["id"] for e in index["frames"]]
    records = read_records(work / "track")
    track_ids = {fid: [track_of(p) for p in records[fid].proposals] for fid in order}
    tracks = {t for ids in track_ids.values() for t in ids if t is not None}
    out = {"frames": len(order), "boxes": sum(len(r.proposals) for r in records.values()), "tracks": len(tracks),
           "tracked_boxes": sum(t is not None for ids in track_ids.values() for t in ids), "by_iou": {}}
    for k, iou in enumerate(ious):
        want = verdicts(spec, work / "track", iou)
        played = play(exe, work / "page", work / "track", want, order, track_ids, bool(tracks),
                      screenshot if k == len(ious) - 1 else None)
        out["by_iou"][f"{iou:g}"] = {"to_reject": sum(v.count("reject") for v in want.values()), **played}
    return out


def table(res: dict) -> str:
    lines = ["| accept at BEV IoU >= | boxes to reject | way | key presses | per box | decisions saved (tracks / "
             "boxes) | boxes off their verdict |", "|---:|---:|---|---:|---:|---:|---:|"]
    for iou, r in res["by_iou"].items():
        for name in ("per box", "per track"):
            w = r[name]
            per = w["presses"] / max(res["boxes"], 1)
            lines.append(f"| {iou} | {r['to_reject']} | {name} | {w['presses']} | {per:.2f} | "
                         f"{w['track_decisions']} / {w['box_decisions']} | {w['wrong_boxes']} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shared", type=Path, default=Path("../shared"))
    ap.add_argument("--iou", type=float, nargs="+", default=[0.5, 0.7],
                    help="BEV IoU a box needs to be accepted; each value is played (default 0.5 0.7)")
    ap.add_argument("--json", type=Path, default=Path("bench/results/review_keys.json"))
    ap.add_argument("--chromium", help="the Chromium executable (default: chromium on PATH)")
    ap.add_argument("--screenshot", type=Path, help="a PNG of the page after the per-track play")
    args = ap.parse_args()
    exe = find_chromium(args.chromium)
    with tempfile.TemporaryDirectory() as tmp:
        res = run_keys(args.shared.resolve(), Path(tmp), exe, tuple(args.iou), args.screenshot)
    print(f"\nArgoverse log: {res['frames']} sweeps, {res['boxes']} boxes ({res['tracked_boxes']} in {res['tracks']} "
          "tracks):\n")
    print(table(res))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    command = "python bench/review_keys.py --iou " + " ".join(f"{v:g}" for v in args.iou)
    args.json.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "command": command, **res}, indent=1))
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
