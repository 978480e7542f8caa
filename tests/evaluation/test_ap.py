"""AP at BEV IoU: KITTI's criterion, all-point interpolation, ties ordered by class and box (never file order)."""
from __future__ import annotations

import numpy as np
import pytest

from hqov3d.data.records import FrameRecord, Proposal
from hqov3d.evaluation.ap import bev_average_precision

CAR = np.array([10.0, 0.0, 0.0, 4.0, 2.0, 1.5, 0.0])


def _record(fid: str, boxes_scores: list[tuple[np.ndarray, float]], name: str = "car") -> FrameRecord:
    rec = FrameRecord(fid, "test", "imcv")
    rec.proposals = [Proposal(np.asarray(b, dtype=np.float64), name, s) for b, s in boxes_scores]
    return rec


def _truth(boxes: list[np.ndarray], name: str = "car"):
    return (np.array(boxes).reshape(-1, 7), [name] * len(boxes), np.ones(len(boxes)))


def test_perfect_ranking_is_one_and_a_false_positive_on_top_costs():
    far = CAR + [20, 0, 0, 0, 0, 0, 0]
    truth = {"a": _truth([CAR])}
    assert bev_average_precision({"a": _record("a", [(CAR, 0.9), (far, 0.1)])}, truth, ["car"])["car"] == 1.0
    assert bev_average_precision({"a": _record("a", [(CAR, 0.1), (far, 0.9)])}, truth, ["car"])["car"] == 0.5


def test_one_box_matches_one_truth_and_misses_lower_recall():
    truth = {"a": _truth([CAR, CAR + [0, 6, 0, 0, 0, 0, 0]])}
    res = bev_average_precision({"a": _record("a", [(CAR, 0.9), (CAR, 0.8)])}, truth, ["car"])
    assert res["car"] == pytest.approx(0.5)  # the duplicate is a false positive; half the truth is found


def test_order_of_the_records_does_not_matter_and_classes_without_truth_are_left_out():
    shifted = CAR + [0.5, 0, 0, 0, 0, 0, 0]
    recs = {"a": _record("a", [(CAR, 0.5), (shifted, 0.5)]), "b": _record("b", [(CAR, 0.7)])}
    truth = {"a": _truth([CAR]), "b": _truth([CAR])}
    one = bev_average_precision(recs, truth, ["car", "bus"])
    recs["a"].proposals.reverse()
    two = bev_average_precision(dict(reversed(list(recs.items()))), truth, ["car", "bus"])
    assert one["car"] == two["car"] and one["mean"] == two["mean"]
    assert np.isnan(one["bus"]) and np.isnan(two["bus"]) and one["mean"] == one["car"]
