"""KITTI AP: hand-worked cases (arithmetic in the comments), devkit rules, properties, and a
differential check against a plain-loop reference written after the devkit's C++."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vsrd.data.kitti_labels import KittiObject
from vsrd.evaluation import (
    EASY,
    HARD,
    MODERATE,
    EvaluationConfig,
    evaluate_frames,
    format_table,
)
from vsrd.iou import bev_iou, iou_2d, iou_3d

ALL_METRICS = [("3d", "0.7"), ("bev", "0.5"), ("2d", "0.3")]


def car(slot: int, score: float | None = None, *, height_px: float = 100.0, type: str = "Car",
        occlusion: int = 0, truncation: float = 0.0, box2d=None) -> KittiObject:
    """A car parked at lateral slot ``slot`` (10 m apart, so different slots never overlap), its
    2D box ``height_px`` tall at a matching image position (boxes of different slots disjoint)."""
    x = 10.0 * slot
    if box2d is None:
        box2d = (200.0 * slot, 100.0, 200.0 * slot + 100.0, 100.0 + height_px)
    return KittiObject(type=type, truncation=truncation, occlusion=occlusion, alpha=0.0,
                       box2d=box2d, dimensions=(1.5, 1.8, 4.0), location=(x, 1.6, 20.0),
                       rotation_y=0.3, score=score)


def ap(result, recall_set="AP40", metric="3d", overlap="0.7", difficulty="easy"):
    return result.ap[recall_set][metric][overlap][difficulty]


def evaluate_uncapped(gt, pred, **kwargs):
    """``evaluate_frames`` with the uncapped recall thresholds: the hand-worked cases below pin
    the matching rules on a handful of boxes, where the devkit's walk (the default, tested in
    its own section and against the devkit port in test_evaluation_devkit.py) would cap AP."""
    config = kwargs.pop("config", EvaluationConfig())
    return evaluate_frames(gt, pred, config=replace(config, recall_thresholds="uncapped"), **kwargs)


# --- hand-worked cases --------------------------------------------------------------------


def test_perfect_predictions_with_many_gt_give_100():
    gt = [[car(slot) for slot in range(5)] for _ in range(10)]  # 50 GT boxes
    pred = [[car(slot, score=0.5 + 0.01 * slot) for slot in range(5)] for _ in range(10)]
    result = evaluate_uncapped(gt, pred)
    for recall_set in ("AP40", "AP11"):
        for metric, overlap in ALL_METRICS:
            for difficulty in ("easy", "moderate", "hard"):
                assert ap(result, recall_set, metric, overlap, difficulty) == pytest.approx(100.0)
    assert (result.frames, result.gt, result.predictions) == (10, 50, 50)


@pytest.mark.parametrize("count", [1, 3, 17, 40])
def test_perfect_predictions_with_few_gt_are_not_capped(count):
    # The devkit's threshold walk would give at most about count / 40 here (e.g. 3 GT: 5 %).
    gt = [[car(slot)] for slot in range(count)]
    pred = [[car(slot, score=0.9)] for slot in range(count)]
    result = evaluate_uncapped(gt, pred)
    assert ap(result) == pytest.approx(100.0)
    assert ap(result, "AP11") == pytest.approx(100.0)


def test_hand_worked_ap_with_misses_and_a_false_positive():
    # 4 GT; detections: TP 0.9, FP 0.8, TP 0.7; two GT missed. TP scores [0.9, 0.7], n = 4.
    # Step k needs ceil(4k/40) = ceil(k/10) TPs: k 0..10 -> 1 TP (threshold 0.9),
    # k 11..20 -> 2 TPs (threshold 0.7), k 21..40 -> never reached (precision 0).
    # Precision at 0.9: 1/1; at 0.7: 2 TP / 3 detections = 2/3.
    # AP40 = (10 * 1 + 10 * 2/3) / 40 = 41.667 %.
    # AP11 uses k = 0, 4, .., 40: 3 x 1 (k 0, 4, 8) + 3 x 2/3 (k 12, 16, 20) + 5 x 0 = 5 / 11.
    # (The devkit's walk: thresholds [0.9, 0.7] only, AP40 = (2/3) / 40 = 1.67 %.)
    gt = [[car(0), car(1), car(2), car(3)]]
    pred = [[car(0, score=0.9), car(5, score=0.8), car(1, score=0.7)]]
    result = evaluate_uncapped(gt, pred)
    for metric, overlap in ALL_METRICS:
        assert ap(result, "AP40", metric, overlap) == pytest.approx(100 * (10 + 20 / 3) / 40)
        assert ap(result, "AP11", metric, overlap) == pytest.approx(100 * 5 / 11)


def test_hand_worked_ap_with_a_top_ranked_false_positive():
    # 2 GT; detections FP 0.9, TP 0.8, TP 0.7. Steps k 0..20 need 1 TP (threshold 0.8:
    # detections {FP, TP}, precision 1/2), k 21..40 need 2 TPs (threshold 0.7, precision 2/3).
    # Monotone: p_k = max over j >= k = 2/3 for every k. AP40 = AP11 = 66.667 %.
    gt = [[car(0), car(1)]]
    pred = [[car(7, score=0.9), car(0, score=0.8), car(1, score=0.7)]]
    result = evaluate_uncapped(gt, pred)
    assert ap(result) == pytest.approx(200 / 3)
    assert ap(result, "AP11") == pytest.approx(200 / 3)


def test_only_counted_gt_without_detections_gives_zero_and_no_gt_gives_none():
    result = evaluate_uncapped([[car(0)]], [[]])
    assert ap(result) == 0.0
    nothing = evaluate_uncapped([[car(0, type="Van")]], [[car(0, score=0.9)]])
    assert ap(nothing) is None
    assert "n/a" in format_table(nothing)


def test_overlap_must_be_strictly_above_the_threshold():
    # 2D boxes (0,0,100,100) and (0,0,100,50): IoU = 5000 / 10000 = 0.5 exactly.
    gt = [[car(0, box2d=(0.0, 0.0, 100.0, 100.0))]]
    pred = [[car(0, score=0.9, box2d=(0.0, 0.0, 100.0, 50.0))]]
    result = evaluate_uncapped(gt, pred, config=replace(EvaluationConfig(), overlaps=(0.5, 0.3)))
    assert ap(result, metric="2d", overlap="0.5") == 0.0
    assert ap(result, metric="2d", overlap="0.3") == pytest.approx(100.0)


def test_strict_overlap_also_applies_when_counting_at_a_threshold():
    # GT 0 with a detection of 2D IoU exactly 0.5 (score 0.9), GT 1 with an exact one (0.8).
    # TP scores [0.8] of n = 2: steps k <= 20 use threshold 0.8, where the 0.5-IoU detection
    # is a FP (precision 1/2); k > 20 unreached. AP40 = 20 * 1/2 / 40 = 25 %.
    gt = [[car(0, box2d=(0.0, 0.0, 100.0, 100.0)), car(1)]]
    pred = [[car(0, score=0.9, box2d=(0.0, 0.0, 100.0, 50.0)), car(1, score=0.8)]]
    result = evaluate_uncapped(gt, pred, config=replace(EvaluationConfig(), overlaps=(0.5,)))
    assert ap(result, metric="2d", overlap="0.5") == pytest.approx(25.0)


def test_counting_pass_takes_the_best_overlap_not_the_best_score():
    # 2D boxes: A (0,0,100,100), B (40,0,140,100), C far away; d1 (25,0,125,100) score 0.9
    # overlaps A by 75/125 = 0.6 and B by 85/115 = 0.74; d2 (-10,0,90,100) score 0.8 overlaps
    # A by 90/110 = 0.82 and B by 50/150 = 0.33; d3 exact on C, score 0.7.
    # Score pass (highest score): A <- d1, B none, C <- d3: TP scores [0.9, 0.7], n = 3.
    # Steps need ceil(3k/40): k 0..13 -> threshold 0.9, k 14..26 -> 0.7, k 27..40 unreached.
    # Counting at 0.9: A <- d1, precision 1. At 0.7 the best overlap decides: A <- d2, B <- d1,
    # C <- d3: 3 TP, no FP, precision 1. AP40 = 26 / 40 = 65 %. (Taking the best-scoring
    # candidate there would leave B unmatched and d2 a FP: precision 2/3, AP40 54.2 %.)
    gt = [[car(0, box2d=(0.0, 0.0, 100.0, 100.0)), car(1, box2d=(40.0, 0.0, 140.0, 100.0)), car(5)]]
    pred = [[car(0, score=0.9, box2d=(25.0, 0.0, 125.0, 100.0)),
             car(0, score=0.8, box2d=(-10.0, 0.0, 90.0, 100.0)), car(5, score=0.7)]]
    result = evaluate_uncapped(gt, pred, config=replace(EvaluationConfig(), overlaps=(0.5,)))
    assert ap(result, metric="2d", overlap="0.5") == pytest.approx(65.0)


def test_ignored_gt_consumes_its_detection_without_counting():
    # GT 0 is occluded (level 2): ignored for Easy and Moderate (max 0, 1), counted for Hard.
    # Its detection (0.95) is consumed, so at threshold 0.5 Easy sees 1 TP and no FP: 100 %.
    # Were it a false positive, precision would be 1/2 everywhere: 50 %.
    gt = [[car(0, occlusion=2), car(1)]]
    pred = [[car(0, score=0.95), car(1, score=0.5)]]
    result = evaluate_uncapped(gt, pred)
    assert result.counted_gt == {"easy": 1, "moderate": 1, "hard": 2}
    for difficulty in ("easy", "moderate", "hard"):
        assert ap(result, difficulty=difficulty) == pytest.approx(100.0)


def test_unmatched_detection_counts_as_false_positive():
    # Counter-check of the test above: the same 0.95 detection far from every GT is a FP:
    # one TP (0.5), thresholds all 0.5, precision 1/2 -> 50 %.
    result = evaluate_uncapped([[car(1)]], [[car(6, score=0.95), car(1, score=0.5)]])
    assert ap(result) == pytest.approx(50.0)


def test_truncation_and_height_set_the_difficulty():
    # Truncation 0.2: over Easy's 0.15, within Moderate's 0.3. A 30 px GT: too small for Easy
    # (40) but counted for Moderate (> 25). 25 px exactly is too small for every level (<= 25).
    gt = [[car(0, truncation=0.2), car(1, height_px=30.0), car(2, height_px=25.0)]]
    result = evaluate_uncapped(gt, [[]])
    assert result.counted_gt == {"easy": 0, "moderate": 2, "hard": 2}


def test_van_is_ignored_for_car_but_other_classes_are_not():
    # The detection on the Van is consumed (AP 100); on a Pedestrian it is a false positive:
    # one TP at 0.8 with one FP at 0.9 above it -> precision 1/2 -> 50 %.
    with_van = evaluate_uncapped([[car(0, type="Van"), car(1)]], [[car(0, score=0.9), car(1, score=0.8)]])
    assert ap(with_van) == pytest.approx(100.0)
    with_person = evaluate_uncapped(
        [[car(0, type="Pedestrian"), car(1)]], [[car(0, score=0.9), car(1, score=0.8)]]
    )
    assert ap(with_person) == pytest.approx(50.0)


def test_detections_under_the_height_limit_are_ignored():
    # A false positive 30 px tall: ignored for Easy (< 40), a FP for Moderate (>= 25):
    # Easy 100 %, Moderate 1 TP at 0.5 under a FP at 0.9 -> 50 %.
    gt = [[car(0)]]
    pred = [[car(0, score=0.5), car(4, score=0.9, height_px=30.0)]]
    result = evaluate_uncapped(gt, pred)
    assert ap(result, difficulty="easy") == pytest.approx(100.0)
    assert ap(result, difficulty="moderate") == pytest.approx(50.0)
    # Exactly 40 px is not under Easy's limit: a counted FP there too (50 %).
    at_limit = evaluate_uncapped(gt, [[car(0, score=0.5), car(4, score=0.9, height_px=40.0)]])
    assert ap(at_limit, difficulty="easy") == pytest.approx(50.0)


def test_dontcare_regions_swallow_false_positives_in_2d_only():
    # A FP (0.9) whose 2D box lies inside a DontCare region: no FP for 2D (1 TP at 0.5, AP 100),
    # still a FP for BEV and 3D (precision 1/2: 50 %). Half inside (share 0.5, not > 0.5) at
    # overlap 0.5: a FP again.
    dontcare = KittiObject(type="DontCare", truncation=0.0, occlusion=0, alpha=0.0,
                           box2d=(1000.0, 0.0, 1400.0, 400.0), dimensions=(1.0, 1.0, 1.0),
                           location=(-100.0, 0.0, 5.0), rotation_y=0.0)
    gt = [[car(0), dontcare]]
    inside = car(5, score=0.9, box2d=(1100.0, 100.0, 1200.0, 200.0))
    result = evaluate_uncapped(gt, [[car(0, score=0.5), inside]])
    assert ap(result, metric="2d", overlap="0.7") == pytest.approx(100.0)
    assert ap(result, metric="bev", overlap="0.7") == pytest.approx(50.0)
    assert ap(result, metric="3d", overlap="0.7") == pytest.approx(50.0)
    assert result.gt == 1
    half = car(5, score=0.9, box2d=(950.0, 100.0, 1050.0, 200.0))
    result = evaluate_uncapped(gt, [[car(0, score=0.5), half]])
    assert ap(result, metric="2d", overlap="0.5") == pytest.approx(50.0)
    assert ap(result, metric="2d", overlap="0.3") == pytest.approx(100.0)


def test_detections_of_other_classes_are_not_evaluated():
    result = evaluate_uncapped([[car(0)]], [[car(3, score=0.9, type="Pedestrian"), car(0, score=0.5)]])
    assert ap(result) == pytest.approx(100.0)
    assert result.predictions == 1


def test_gt_order_decides_who_gets_a_shared_detection():
    # Two GT boxes 1 m apart (x 0 and 1), one detection at x 0.5 overlapping both (BEV IoU
    # 0.6 with each: intersection 3 x 1.8, union 2 x 7.2 - 5.4). The first GT takes it, the
    # second stays a miss: 1 TP of 2 GT -> steps k <= 20 precision 1, others 0 -> AP40 50 %.
    first = replace(car(0), location=(0.0, 1.6, 20.0), rotation_y=0.0)
    second = replace(first, location=(1.0, 1.6, 20.0))
    between = replace(first, location=(0.5, 1.6, 20.0), score=0.9)
    result = evaluate_uncapped([[first, second]], [[between]])
    assert ap(result, metric="bev", overlap="0.5") == pytest.approx(50.0)


def test_static_and_moving_subsets():
    # GT 0 static, GT 1 moving; detections exactly on both. Each subset counts one GT and
    # consumes the other's detection: 100 %. With only the static one detected, "moving" has
    # 1 GT and no TP: 0 %; "all" has 1 TP of 2 GT: steps k <= 20 precision 1 -> 50 %.
    gt, moving = [[car(0), car(1)]], [[False, True]]
    both = [[car(0, score=0.9), car(1, score=0.8)]]
    static_only = [[car(0, score=0.9)]]
    for objects in ("static", "moving"):
        result = evaluate_uncapped(gt, both, gt_moving=moving, objects=objects)
        assert ap(result) == pytest.approx(100.0)
        assert result.gt == 1
    assert ap(evaluate_uncapped(gt, static_only, gt_moving=moving, objects="moving")) == 0.0
    assert ap(evaluate_uncapped(gt, static_only, gt_moving=moving, objects="all")) == pytest.approx(50.0)
    with pytest.raises(ValueError, match="gt_moving"):
        evaluate_uncapped(gt, both, objects="moving")


def test_min_frame_confidence_keeps_confident_frames():
    # Frame 0: perfect, scores 0.9. Frame 1: a wrong detection (0.5), its GT missed.
    # Frame 2: GT, no predictions (mean counts as 0).
    gt = [[car(0)], [car(1)], [car(2)]]
    pred = [[car(0, score=0.9)], [car(6, score=0.5)], []]
    everything = evaluate_uncapped(gt, pred)
    assert everything.frames == 3
    assert evaluate_uncapped(gt, pred, min_frame_confidence=0.0).frames == 3
    confident = evaluate_uncapped(gt, pred, min_frame_confidence=0.8)
    assert (confident.frames, confident.gt, confident.predictions) == (1, 1, 1)
    assert ap(confident) == pytest.approx(100.0)
    # 0.5 keeps frames 0 and 1: n = 2, one TP at 0.9 (precision 1 up to k = 20) -> 50 %.
    middle = evaluate_uncapped(gt, pred, min_frame_confidence=0.5)
    assert middle.frames == 2 and ap(middle) == pytest.approx(50.0)


def test_predictions_need_scores():
    with pytest.raises(ValueError, match="score"):
        evaluate_uncapped([[car(0)]], [[car(0)]])


def test_json_shape():
    data = evaluate_uncapped([[car(0)]], [[car(0, score=0.9)]]).to_json()
    assert set(data) == {"Car", "frames", "gt", "predictions", "warnings"}
    assert set(data["Car"]) == {"AP40", "AP11"}
    for by_metric in data["Car"].values():
        assert set(by_metric) == {"3d", "bev", "2d"}
        for by_overlap in by_metric.values():
            assert list(by_overlap) == ["0.7", "0.5", "0.3"]
            for by_difficulty in by_overlap.values():
                assert list(by_difficulty) == ["easy", "moderate", "hard"]


# --- properties -----------------------------------------------------------------------------

scene = st.lists(  # per detection: (hits a GT?, score)
    st.tuples(st.booleans(), st.floats(0.01, 1.0)), min_size=1, max_size=12
)


def clean_scene(hits, gt_count=8):
    """GT in slots 0..7; a hitting detection takes the next free slot, a miss goes to slots
    20+ (far from all GT)."""
    gt = [[car(slot) for slot in range(gt_count)]]
    detections, next_gt = [], 0
    for index, (hit, score) in enumerate(hits):
        if hit and next_gt < gt_count:
            detections.append(car(next_gt, score=score))
            next_gt += 1
        else:
            detections.append(car(20 + index, score=score))
    return gt, [detections]


@settings(max_examples=40, deadline=None)
@given(scene, st.lists(st.floats(0.01, 1.0), min_size=1, max_size=4))
def test_extra_false_positives_never_raise_ap(hits, extra_scores):
    gt, pred = clean_scene(hits)
    extra = [car(40 + i, score=s) for i, s in enumerate(extra_scores)]
    before = evaluate_uncapped(gt, pred, config=replace(EvaluationConfig(), metrics=("bev",)))
    after = evaluate_uncapped(gt, [pred[0] + extra], config=replace(EvaluationConfig(), metrics=("bev",)))
    for recall_set in ("AP40", "AP11"):
        assert ap(after, recall_set, "bev") <= ap(before, recall_set, "bev") + 1e-9


@settings(max_examples=40, deadline=None)
@given(scene, st.data())
def test_worse_ranking_never_raises_ap(hits, data):
    # Lower the score of one true positive: every TP count is reached with at least as many FPs.
    gt, pred = clean_scene(hits)
    config = replace(EvaluationConfig(), metrics=("bev",))
    true_positives = [i for i, d in enumerate(pred[0]) if d.location[0] < 100]
    if not true_positives:
        return
    index = data.draw(st.sampled_from(true_positives))
    lowered = list(pred[0])
    lowered[index] = replace(lowered[index], score=lowered[index].score * data.draw(st.floats(0, 1)))
    before, after = evaluate_uncapped(gt, pred, config=config), evaluate_uncapped(gt, [lowered], config=config)
    for recall_set in ("AP40", "AP11"):
        assert ap(after, recall_set, "bev") <= ap(before, recall_set, "bev") + 1e-9


# --- differential check against a plain-loop reference -------------------------------------


def reference_ap(gt_frames, pred_frames, metric, min_overlap, difficulty, recall_set, mode):
    """A loop-by-loop transcription of the devkit's cleanData / computeStatistics / getThresholds
    / eval_class (``mode="devkit"``), or with the uncapped per-step thresholds (the k-th step's
    threshold is the ceil(k n / 40)-th best TP score)."""
    def overlap_matrix(dets, gts):  # (D, G), from the separately tested IoU module
        if metric == "2d":
            return iou_2d(np.array([d.box2d for d in dets])[:, None], np.array([g.box2d for g in gts])[None])
        dets3d, gts3d = (np.array([[*o.centre, *o.size_lhw, o.rotation_y] for o in objects])
                         for objects in (dets, gts))
        return (bev_iou if metric == "bev" else iou_3d)(dets3d[:, None], gts3d[None])

    overlaps = [overlap_matrix(dets, gts).tolist() if dets and gts else None
                for gts, dets in zip(gt_frames, pred_frames)]

    ignored_gt, ignored_det, n_gt = [], [], 0
    for gts, dets in zip(gt_frames, pred_frames):
        frame_gt = []
        for g in gts:
            valid = 1 if g.type == "Car" else 0 if g.type == "Van" else -1
            height = g.box2d[3] - g.box2d[1]
            ignore = (g.occlusion > difficulty.max_occlusion or g.truncation > difficulty.max_truncation
                      or height <= difficulty.min_height)
            if valid == 1 and not ignore:
                frame_gt.append(0)
                n_gt += 1
            elif valid == 0 or (ignore and valid == 1):
                frame_gt.append(1)
            else:
                frame_gt.append(-1)
        frame_det = []
        for d in dets:
            if abs(d.box2d[3] - d.box2d[1]) < difficulty.min_height:
                frame_det.append(1)
            elif d.type == "Car":
                frame_det.append(0)
            else:
                frame_det.append(-1)
        ignored_gt.append(frame_gt)
        ignored_det.append(frame_det)

    def statistics(gts, dets, i_gt, i_det, compute_fp, threshold, frame_overlaps):
        tp = fp = 0
        scores = []
        assigned = [False] * len(dets)
        below = [compute_fp and d.score < threshold for d in dets]
        for i, g in enumerate(gts):
            if i_gt[i] == -1:
                continue
            det_index, valid, max_iou, assigned_ignored = -1, None, 0.0, False
            for j, d in enumerate(dets):
                if i_det[j] == -1 or assigned[j] or below[j]:
                    continue
                o = frame_overlaps[j][i]
                if not compute_fp and o > min_overlap and (valid is None or d.score > valid):
                    det_index, valid = j, d.score
                elif compute_fp and o > min_overlap and (o > max_iou or assigned_ignored) and i_det[j] == 0:
                    max_iou, det_index, valid, assigned_ignored = o, j, 1, False
                elif compute_fp and o > min_overlap and valid is None and i_det[j] == 1:
                    det_index, valid, assigned_ignored = j, 1, True
            if valid is None:
                continue
            if i_gt[i] == 1 or i_det[det_index] == 1:
                assigned[det_index] = True
            else:
                tp += 1
                scores.append(dets[det_index].score)
                assigned[det_index] = True
        if compute_fp:
            fp = sum(1 for j in range(len(dets))
                     if not (assigned[j] or i_det[j] != 0 or below[j]))
            stuff = 0
            for region in (g for g in gts if g.type == "DontCare" and metric == "2d"):
                for j, d in enumerate(dets):
                    if assigned[j] or i_det[j] != 0 or below[j]:
                        continue
                    x1, y1, x2, y2 = d.box2d
                    inter = (max(0.0, min(x2, region.box2d[2]) - max(x1, region.box2d[0]))
                             * max(0.0, min(y2, region.box2d[3]) - max(y1, region.box2d[1])))
                    if inter / ((x2 - x1) * (y2 - y1)) > min_overlap:
                        assigned[j] = True
                        stuff += 1
            fp -= stuff
        return tp, fp, scores

    if n_gt == 0:
        return None
    scores = []
    for f in range(len(gt_frames)):
        scores += statistics(gt_frames[f], pred_frames[f], ignored_gt[f], ignored_det[f], False, 0,
                             overlaps[f])[2]
    scores.sort(reverse=True)
    if mode == "uncapped":
        slots = [scores[max(1, math.ceil(k * n_gt / 40)) - 1]
                 if max(1, math.ceil(k * n_gt / 40)) <= len(scores) else None for k in range(41)]
    else:  # getThresholds: one recall position per score, taken when nearest the target
        slots, current = [], 0.0
        for i, score in enumerate(scores):
            left = (i + 1) / n_gt
            right = (i + 2) / n_gt if i < len(scores) - 1 else left
            if right - current < current - left and i < len(scores) - 1:
                continue
            slots.append(score)
            current += 1 / 40.0
        slots = (slots + [None] * 41)[:41]
    precision = []
    for threshold in slots:
        if threshold is None:
            precision.append(0.0)
            continue
        tp = fp = 0
        for f in range(len(gt_frames)):
            t, p, _ = statistics(gt_frames[f], pred_frames[f], ignored_gt[f], ignored_det[f], True,
                                 threshold, overlaps[f])
            tp, fp = tp + t, fp + p
        precision.append(tp / (tp + fp) if tp + fp else 0.0)
    precision = [max(precision[k:]) for k in range(41)]
    chosen = precision[1:] if recall_set == "AP40" else precision[::4]
    return 100 * sum(chosen) / len(chosen)


def random_scene(rng, frames):
    """Crowded frames: jittered cars (some Vans, some occluded, truncated or small, a few of
    other classes) and noisy, overlapping detections with random scores."""
    gt_frames, pred_frames = [], []
    for _ in range(frames):
        gts, dets = [], []
        for slot in range(rng.integers(0, 7)):  # crowded: detections overlap several GT
            x, z, yaw = rng.uniform(-3, 3), rng.uniform(15, 20), rng.uniform(-math.pi, math.pi)
            top, height = rng.uniform(50, 150), rng.choice([20.0, 30.0, 60.0, 120.0])
            left = 30 * x + 400
            g = KittiObject(type=str(rng.choice(["Car", "Car", "Car", "Van", "Pedestrian"])),
                            truncation=float(rng.choice([0.0, 0.2, 0.4, 0.8])),
                            occlusion=int(rng.integers(0, 4)), alpha=0.0,
                            box2d=(left, top, left + 1.5 * height, top + height),
                            dimensions=(1.5, 1.8, 4.0), location=(x, 1.6, z), rotation_y=yaw)
            gts.append(g)
            for _ in range(rng.integers(0, 3)):
                jitter = rng.normal(0, [0.6, 0.05, 0.6])
                shift = rng.normal(0, 8, 4)
                dets.append(replace(
                    g, type="Car" if rng.random() < 0.9 else "Cyclist",
                    location=tuple(np.array(g.location) + jitter),
                    rotation_y=g.rotation_y + rng.normal(0, 0.2),
                    box2d=tuple(np.array(g.box2d) + shift),
                    score=float(rng.choice([rng.random(), 0.5])),  # ties included
                ))
        if rng.random() < 0.5:
            left, top = rng.uniform(250, 450), rng.uniform(50, 150)
            gts.append(KittiObject(type="DontCare", truncation=0.0, occlusion=0, alpha=0.0,
                                   box2d=(left, top, left + 80, top + 60), dimensions=(1.0, 1.0, 1.0),
                                   location=(0.0, 0.0, 50.0), rotation_y=0.0))
        for _ in range(rng.integers(0, 3)):
            x, z = rng.uniform(-4, 4), rng.uniform(14, 21)
            top, height = rng.uniform(50, 150), rng.choice([30.0, 60.0])
            dets.append(KittiObject(type="Car", truncation=0.0, occlusion=0, alpha=0.0,
                                    box2d=(30 * x + 400, top, 30 * x + 400 + 1.5 * height, top + height),
                                    dimensions=(1.5, 1.8, 4.0), location=(x, 1.6, z),
                                    rotation_y=rng.uniform(-3, 3), score=float(rng.random())))
        gt_frames.append(gts)
        pred_frames.append(dets)
    return gt_frames, pred_frames


@pytest.mark.parametrize("mode", ["devkit", "uncapped"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_matches_plain_loop_reference(seed, mode):
    rng = np.random.default_rng(seed)
    gt_frames, pred_frames = random_scene(rng, frames=20)
    config = replace(EvaluationConfig(), overlaps=(0.5, 0.3), recall_thresholds=mode)
    result = evaluate_frames(gt_frames, pred_frames, config=config)
    checked = 0
    for metric in ("3d", "bev", "2d"):
        for overlap in (0.5, 0.3):
            for difficulty in (EASY, MODERATE, HARD):
                for recall_set in ("AP40", "AP11"):
                    expected = reference_ap(gt_frames, pred_frames, metric, overlap, difficulty, recall_set,
                                            mode)
                    got = ap(result, recall_set, metric, f"{overlap:g}", difficulty.name)
                    if expected is None:
                        assert got is None
                    else:
                        assert got == pytest.approx(expected, abs=1e-9), (metric, overlap, difficulty)
                        checked += expected > 0
    assert checked > 10  # the scenes produce real, non-trivial APs
