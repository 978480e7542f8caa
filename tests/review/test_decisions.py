"""Review decisions: validated on read, applied by ``export --decisions`` and scored by ``evaluate --decisions``."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hqov3d.classes import BASE_CLASSES
from hqov3d.data import DatasetSpec
from hqov3d.data.io import load_pickle_safely
from hqov3d.data.records import read_records
from hqov3d.errors import DataError
from hqov3d.pipeline.export import ExportConfig, run_export
from hqov3d.review.decisions import SCHEMA, apply_decisions, parse_decisions, proposal_key, run_identity


def _novel(rec, count):
    """Indices of the first ``count`` proposals of a non-base class (those an export writes)."""
    return [i for i, p in enumerate(rec.proposals) if p.name not in BASE_CLASSES][:count]


def _file(run, frames: dict) -> dict:
    return {"schema": SCHEMA, "version": 1, "run": {"fingerprint": run_identity(run)[0]}, "decisions": frames}


@pytest.fixture(scope="module")
def made(review_run):
    """A decisions file on the run: in one frame reject one box, accept one, re-class one and turn one."""
    records = read_records(review_run)
    fid = max(records, key=lambda f: len(_novel(records[f], 9)))
    rec = records[fid]
    rej, acc, cls, yaw = _novel(rec, 4)
    key = {i: proposal_key(i, rec.proposals[i]) for i in (rej, acc, cls, yaw)}
    new = "truck" if rec.proposals[cls].name != "truck" else "bus"  # a novel class: base ones come from GT
    frames = {fid: {key[rej]: {"action": "reject"}, key[acc]: {"action": "accept"},
                    key[cls]: {"action": "accept", "name": new}, key[yaw]: {"action": "accept", "yaw_offset": 90}}}
    return {"fid": fid, "rec": rec, "idx": (rej, acc, cls, yaw), "new": new, "data": _file(review_run, frames)}


def test_decisions_apply_drops_edits_and_marks(review_run, made):
    records = read_records(review_run)
    fp, classes = run_identity(review_run)
    dec = parse_decisions(made["data"], records, classes, fp)
    assert dec.counts() == {"reviewed": 4, "accepted": 3, "rejected": 1, "class_changed": 1, "yaw_changed": 1,
                            "box_edited": 0, "tracks": 0, "tracks_rejected": 0, "tracks_resized": 0}
    rec, reviewed = apply_decisions(made["rec"], dec)
    rej, acc, cls, yaw = made["idx"]
    old = made["rec"].proposals
    assert len(rec.proposals) == len(old) - 1 and sum(reviewed) == 3
    kept = [i for i in range(len(old)) if i != rej]
    by_old = dict(zip(kept, rec.proposals))
    assert by_old[cls].name == made["new"] and by_old[acc].name == old[acc].name
    np.testing.assert_allclose(by_old[yaw].box[:6], old[yaw].box[:6])
    assert np.isclose(np.cos(by_old[yaw].box[6] - old[yaw].box[6] - np.pi / 2), 1.0)
    assert apply_decisions(made["rec"], None)[0].proposals == made["rec"].proposals


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(schema="x"), "not a review decisions file"),
    (lambda d: d.update(version=9), "version 9"),
    (lambda d: d.update(tracks={}), "'tracks' are decisions of version 2"),
    (lambda d: next(iter(next(iter(d["decisions"].values())).values())).update(box=[0, 0, 0, 1, 1, 1, 0]),
     "unknown keys"),
    (lambda d: d["run"].update(fingerprint="0" * 32), "made for another run"),
    (lambda d: d["decisions"].update({"no-such-frame": {}}), "no record of this frame"),
    (lambda d: next(iter(d["decisions"].values())).update({"0:deadbeef": {"action": "accept"}}), "no proposal"),
    (lambda d: next(iter(next(iter(d["decisions"].values())).values())).update(action="maybe"), "action must be"),
    (lambda d: next(iter(next(iter(d["decisions"].values())).values())).update(name="unicorn"), "unknown class"),
    (lambda d: next(iter(next(iter(d["decisions"].values())).values())).update(yaw_offset=45), "yaw_offset"),
])
def test_bad_decisions_are_clear_errors(review_run, made, mutate, message):
    data = json.loads(json.dumps(made["data"]))
    mutate(data)
    fp, classes = run_identity(review_run)
    with pytest.raises(DataError, match=message):
        parse_decisions(data, read_records(review_run), classes, fp, "d.json")


def test_export_honours_the_decisions(synth_world, review_run, made, tmp_path):
    dfile = tmp_path / "decisions.json"
    dfile.write_text(json.dumps(made["data"]))
    spec = DatasetSpec(str(synth_world))
    plain = run_export(review_run, spec, tmp_path / "plain.pkl", ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES,
                                                                              score_threshold=0.0), progress=False)
    cfg = ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=0.0, decisions=dfile)
    summary = run_export(review_run, spec, tmp_path / "rev.pkl", cfg, progress=False)
    assert summary.labels["pseudo"] == plain.labels["pseudo"] - 1 and summary.labels["reviewed"] == 3
    assert summary.review["rejected"] == 1
    infos = load_pickle_safely(tmp_path / "rev.pkl")
    plain_infos = load_pickle_safely(tmp_path / "plain.pkl")
    cats = {v: k for k, v in infos["metainfo"]["categories"].items()}
    entry = next(e for e in infos["data_list"] if e["token"] == made["fid"])
    pseudo = [i for i in entry["instances"] if i["is_pseudo"]]
    old = made["rec"].proposals
    rej, acc, cls, yaw = made["idx"]
    boxes = np.array([i["bbox_3d"] for i in pseudo])
    assert not np.any(np.all(np.isclose(boxes, old[rej].box, atol=1e-4), axis=1))  # the rejected one is gone
    turned = [i for i in pseudo if np.allclose(i["bbox_3d"][:6], old[yaw].box[:6], atol=1e-4)]
    assert len(turned) == 1 and turned[0]["is_reviewed"]
    assert not np.isclose(turned[0]["bbox_3d"][6], old[yaw].box[6], atol=1e-3)
    renamed = [i for i in pseudo if np.allclose(i["bbox_3d"], old[cls].box, atol=1e-4)]
    assert len(renamed) == 1 and cats[renamed[0]["bbox_label_3d"]] == made["new"] and renamed[0]["is_reviewed"]
    assert sum(i["is_reviewed"] for i in pseudo) == 3
    assert all("is_reviewed" in i for e in infos["data_list"] for i in e["instances"])
    assert not any(i["is_reviewed"] for e in infos["data_list"] for i in e["instances"] if not i["is_pseudo"])
    assert all("is_reviewed" not in i for e in plain_infos["data_list"] for i in e["instances"])
    items = [c for cams in entry["cam_instances"].values() for c in cams]
    assert items and all("is_reviewed" in c for c in items) and any(c["is_reviewed"] for c in items)
    cfg = ExportConfig(to="openpcdet", base_classes=BASE_CLASSES, score_threshold=0.0, decisions=dfile)
    run_export(review_run, spec, tmp_path / "pcdet.pkl", cfg, progress=False)
    info = next(i for i in load_pickle_safely(tmp_path / "pcdet.pkl") if i["token"] == made["fid"])
    assert info["is_reviewed"].dtype == bool and info["is_reviewed"].sum() == 3
    assert not (info["is_reviewed"] & ~info["is_pseudo"]).any()


def test_evaluate_reports_before_and_after(synth_world, review_run, made, tmp_path):
    from hqov3d.cli import app

    records = read_records(review_run)
    frames = {f: {proposal_key(i, p): {"action": "reject"} for i, p in enumerate(r.proposals)}
              for f, r in records.items()}
    dfile = tmp_path / "reject_all.json"
    dfile.write_text(json.dumps(_file(review_run, frames)))
    res = CliRunner().invoke(app, ["evaluate", str(review_run), "--data", str(synth_world), "--out",
                                   str(tmp_path / "e"), "--decisions", str(dfile), "--set", "pictures=false"])
    assert res.exit_code == 0, res.output
    assert "before / after review" in res.output and "(after review)" in res.output
    metrics = json.loads((tmp_path / "e" / "metrics.json").read_text())
    rv = metrics["review"]
    assert rv["before"]["all"]["pred"] == sum(len(r.proposals) for r in records.values())
    assert rv["after"]["all"]["pred"] == 0 and rv["after"]["all"]["recall_bev@0.5"] == 0
    assert rv["before"]["all"]["mean_bev_iou"] > 0 and rv["counts"]["rejected"] == rv["before"]["all"]["pred"]
    assert "## Before and after review" in (tmp_path / "e" / "report.md").read_text()


@pytest.mark.slow
def test_a_bad_decisions_file_is_one_line_exit_2(synth_world, review_run, tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": SCHEMA, "version": 1, "decisions": {"nope": {}}}))
    res = subprocess.run([sys.executable, "-m", "hqov3d.cli", "export", str(review_run), "--data", str(synth_world),
                          "--out", str(tmp_path / "x.pkl"), "--decisions", str(bad)], capture_output=True, text=True)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "bad.json: frame nope: the run has no record of this frame" in res.stderr
    assert not (tmp_path / "x.pkl").exists()


def test_an_accepted_box_is_exported_whatever_its_score(synth_world, review_run, made, tmp_path):
    dfile = tmp_path / "decisions.json"
    dfile.write_text(json.dumps(made["data"]))
    spec = DatasetSpec(str(synth_world))
    _, acc, _, _ = made["idx"]
    box = made["rec"].proposals[acc].box
    above = made["rec"].proposals[acc].score + 1e-3  # a threshold the accepted box's score does not reach

    def exported(decisions):
        out = tmp_path / f"{'rev' if decisions else 'plain'}-hi.pkl"
        run_export(review_run, spec, out, ExportConfig(to="mmdet3d", base_classes=BASE_CLASSES, score_threshold=above,
                                                       decisions=decisions), progress=False)
        entry = next(e for e in load_pickle_safely(out)["data_list"] if e["token"] == made["fid"])
        return any(np.allclose(i["bbox_3d"], box, atol=1e-4) for i in entry["instances"] if i["is_pseudo"])

    assert not exported(None) and exported(dfile)
