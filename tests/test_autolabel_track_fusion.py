"""Fusing a parked car's boxes over the targets that label it (``robust.track_fusion``)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import box_scene as scene
from box_scene import one_thread  # noqa: F401  (autouse fixture)
from vsrd.autolabel.outputs import label_path, target_record_path
from vsrd.autolabel.run import label_sequence
from vsrd.autolabel.track_fusion import PER_TARGET_LABELS, TrackBox, fuse_sequence_labels, medoid
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.sequence import DataError
from vsrd.data.kitti_labels import kitti_object_from_box, read_kitti_labels, write_kitti_labels

GROUPS = {2: range(0, 6), 9: range(6, 13), 16: range(13, 20)}
"""Three targets of the box scene and their groups of frames."""


def _box(x: float, weight: int = 1, yaw: float = 0.0) -> TrackBox:
    return TrackBox(0, weight, np.zeros(3), np.array([4.0, 1.5, 1.8]), 0.0, np.array([x, 0.0, 10.0]), yaw, 0.8)


def test_medoid_is_the_box_the_others_agree_with():
    boxes = [_box(0.0), _box(0.3), _box(-0.2), _box(3.5, yaw=1.2)]  # one fit off and turned
    best, agreement = medoid(boxes)
    assert best == 0  # the middle of the three that agree, not the outlier
    assert 0.5 < agreement < 0.8  # two of three others overlap it well, the outlier not at all
    # Weighted by the frames each target labels: the outlier labeling 5 frames outvotes two.
    boxes = [_box(0.0), _box(0.3), _box(3.5, weight=5, yaw=1.2)]
    assert medoid(boxes)[0] == 2
    assert medoid([_box(0.0)]) == (0, None)


def _true_box(car, frame):
    """(centre, size, yaw) of a car in a frame's camera (= its aligned frame: no pitch)."""
    return scene.car_in_camera(car, frame)


def _write_records(out, sequence, shifted=(9,), moving_at=()):
    """Three targets' records and own labels: car 26003 2.5 m too deep in the targets
    ``shifted`` and right in the others; car 26008 right everywhere but in the targets
    ``moving_at``, which flag it moving and place it 1.5 m to the side."""
    for target, group in GROUPS.items():
        boxes, per_frame = [], {}
        for car in scene.CARS:
            centre, size, yaw = _true_box(car, target)
            if car[0] == 3 and target in shifted:
                centre = centre + np.array([0.0, 0.0, 2.5])
            if car[0] == 8 and target in moving_at:
                centre = centre + np.array([1.5, 0.0, 0.0])
            boxes.append({"instance_id": 26000 + car[0], "centre": centre.tolist(),
                          "size_lhw": size.tolist(), "yaw": yaw, "confidence": 0.5 + car[0] / 100,
                          "centre_camera": centre.tolist(), "yaw_camera": yaw,
                          **({"moving": True} if target in moving_at and car[0] == 8 else {})})
        for frame in group:
            ids, objects = [], []
            for box in boxes:
                shift = scene.camera_to_world(frame)[:3, 3] - scene.camera_to_world(target)[:3, 3]
                centre = np.array(box["centre"]) - np.array([-shift[1], -shift[2], shift[0]])
                objects.append(kitti_object_from_box(centre, np.array(box["size_lhw"]), box["yaw"],
                                                     (1.0, 1.0, 20.0, 20.0), box["confidence"]))
                ids.append(box["instance_id"])
            write_kitti_labels(label_path(out, sequence.name, frame, PER_TARGET_LABELS), objects)
            per_frame[str(frame)] = ids
        record = {"sequence": sequence.name, "target_frame": target, "group_frames": list(group),
                  "aligned_to_camera": np.eye(3).tolist(), "boxes": boxes,
                  "label_instance_ids": per_frame}
        path = target_record_path(out, sequence.name, target)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record))


@pytest.fixture
def sequence(tmp_path):
    return read_kitti360(scene.write_box_scene(tmp_path / "kitti360"), scene.SEQUENCE)


def _by_depth(objects):
    return sorted(objects, key=lambda o: o.location[2])


def test_fused_labels_give_every_frame_the_agreed_box(sequence, tmp_path):
    out = tmp_path / "out"
    _write_records(out, sequence)
    summary = fuse_sequence_labels(sequence, out)
    assert summary["instances"]["26003"]["target_frame"] in (2, 16)  # not the shifted fit
    assert summary["instances"]["26003"]["boxes"] == 3
    for frame in range(20):
        fused = read_kitti_labels(label_path(out, sequence.name, frame))
        assert len(fused) == 2
        near = min(fused, key=lambda o: abs(o.location[0] - _true_box(scene.CARS[0], frame)[0][0]))
        centre, size, yaw = _true_box(scene.CARS[0], frame)
        # Frames 6..12 had the 2.5 m deeper box of target 9; now they have the agreed one.
        assert np.allclose(near.centre, centre, atol=1e-4), frame
        assert near.score == pytest.approx(0.53)  # the medoid's own confidence
    # The per-target labels stay as they were.
    shifted = read_kitti_labels(label_path(out, sequence.name, 9, PER_TARGET_LABELS))
    assert any(np.allclose(o.centre, _true_box(scene.CARS[0], 9)[0] + [0, 0, 2.5], atol=1e-4)
               for o in shifted)
    written = json.loads((out / "fusion" / f"{sequence.name}.json").read_text())
    assert written == summary


def test_agreement_confidence_marks_down_a_car_its_targets_disagree_on(sequence, tmp_path):
    out = tmp_path / "out"
    _write_records(out, sequence)
    summary = fuse_sequence_labels(sequence, out, confidence="agreement")
    agreement = summary["instances"]["26003"]["agreement"]
    assert 0.5 < agreement < 0.75  # of the two others (7 frames each) one agrees, one at IoU ~0.25
    assert summary["instances"]["26008"]["agreement"] == pytest.approx(1.0, abs=1e-6)
    scores = {round(o.score, 4) for o in read_kitti_labels(label_path(out, sequence.name, 4))}
    assert scores == {round(0.53 * agreement, 4), round(0.58 * 1.0, 4)}


def test_moving_boxes_keep_their_own_labels(sequence, tmp_path):
    out = tmp_path / "out"
    _write_records(out, sequence, moving_at=(9,))
    fuse_sequence_labels(sequence, out)
    for frame in GROUPS[9]:
        own = read_kitti_labels(label_path(out, sequence.name, frame, PER_TARGET_LABELS))
        fused = read_kitti_labels(label_path(out, sequence.name, frame))
        assert _by_depth(fused)[-1] == _by_depth(own)[-1]  # car 26008 (farther): its line as written
    # In the other targets 26008 is fused over its two static boxes only.
    summary = json.loads((out / "fusion" / f"{sequence.name}.json").read_text())
    assert summary["instances"]["26008"]["boxes"] == 2


def test_a_fused_box_out_of_a_frame_is_left_out(sequence, tmp_path):
    out = tmp_path / "out"
    _write_records(out, sequence)
    # Every target's box of 26003 20 m back, behind every camera of the sequence.
    for target in GROUPS:
        path = target_record_path(out, sequence.name, target)
        record = json.loads(path.read_text())
        box = record["boxes"][0]
        box["centre"][2] = box["centre_camera"][2] = box["centre"][2] - 20.0
        path.write_text(json.dumps(record))
    fuse_sequence_labels(sequence, out)
    assert all(len(read_kitti_labels(label_path(out, sequence.name, f))) == 1 for f in range(20))


def _fusion_config(steps=4):
    config = scene.scene_config().with_steps(steps)
    return dataclasses.replace(config, robust=dataclasses.replace(config.robust, track_fusion="medoid"))


def test_label_sequence_fuses_once_every_shard_is_done(tmp_path):
    sequence = read_kitti360(scene.write_box_scene(tmp_path / "kitti360"), scene.SEQUENCE)
    out = tmp_path / "out"
    # The box scene plans one target: shard 1 of 2 has none, and the plan is not complete.
    assert not label_sequence(sequence, out, _fusion_config(), shard=(1, 2), progress=False).fused
    assert not (out / "labels").exists()
    summary = label_sequence(sequence, out, _fusion_config(), shard=(0, 2), progress=False)
    assert summary.fused and summary.labeled == 1
    record = json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())
    assert record["label_instance_ids"]["9"] == sorted(b["instance_id"] for b in record["boxes"])
    for frame in range(20):  # one target per car: nothing to fuse, its own labels stand
        own = read_kitti_labels(label_path(out, scene.SEQUENCE, frame, PER_TARGET_LABELS))
        assert read_kitti_labels(label_path(out, scene.SEQUENCE, frame)) == own and len(own) == 2


def test_without_fusion_labels_go_where_they_always_did(tmp_path):
    sequence = read_kitti360(scene.write_box_scene(tmp_path / "kitti360"), scene.SEQUENCE)
    out = tmp_path / "out"
    summary = label_sequence(sequence, out, scene.scene_config().with_steps(4), progress=False)
    assert not summary.fused
    assert not (out / PER_TARGET_LABELS).exists() and not (out / "fusion").exists()
    assert len(read_kitti_labels(label_path(out, scene.SEQUENCE, 9))) == 2


def test_robust_fuses_and_the_paper_does_not():
    from vsrd.autolabel.config import paper_preset, robust_preset

    assert robust_preset().robust.track_fusion == "medoid-masks"
    assert paper_preset().robust.track_fusion == "none"
    assert robust_preset().robust.min_sources == 8 and paper_preset().robust.min_sources == 0
    assert robust_preset().robust.track_fusion_merged_fill == 0.5
    assert paper_preset().robust.track_fusion_merged_fill == 0.0


def test_a_record_from_before_fusion_is_refused_by_name(sequence, tmp_path):
    from vsrd.data.sequence import DataError

    out = tmp_path / "out"
    _write_records(out, sequence)
    path = target_record_path(out, sequence.name, 9)
    record = json.loads(path.read_text())
    del record["label_instance_ids"]
    path.write_text(json.dumps(record))
    with pytest.raises(DataError, match="0000000009.json.*label_instance_ids"):
        fuse_sequence_labels(sequence, out)


def test_mask_fit_scores_each_box_on_the_masks_of_the_whole_track(sequence, tmp_path):
    from vsrd.autolabel.track_fusion import static_boxes_by_instance
    from vsrd.autolabel.track_mask_fit import TrackMaskFit
    from vsrd.report.records import read_target_record

    out = tmp_path / "out"
    _write_records(out, sequence)
    folder = target_record_path(out, sequence.name, 0).parent
    records = [read_target_record(path) for path in sorted(folder.glob("*.json"))]
    boxes = static_boxes_by_instance(records, sequence)[26003]
    fit = TrackMaskFit(sequence, scene.scene_config())
    assert fit.track_frames(26003) == list(range(20))  # a mask in every frame
    right, deep, right_again = fit(26003, boxes)  # targets 2, 9 (2.5 m too deep), 16
    assert right > 0.9 and right_again > 0.9 and deep < 0.6
    # Scored on 4 frames of the 20, spread over the track, the ranking holds.
    few = TrackMaskFit(sequence, scene.scene_config(), max_frames=4)(26003, boxes)
    assert few[1] < 0.7 < min(few[0], few[2])
    assert fit.track_frames(12345) == [] and not fit(12345, boxes).any()  # never seen


def test_mask_fit_overrules_a_majority_the_masks_disagree_with(sequence, tmp_path):
    from vsrd.autolabel.track_mask_fit import TrackMaskFit

    out = tmp_path / "out"
    _write_records(out, sequence, shifted=(9, 16))  # two of three targets 2.5 m too deep
    plain = fuse_sequence_labels(sequence, out)
    assert plain["instances"]["26003"]["target_frame"] in (9, 16)  # the majority wins
    assert plain["mask_fit"] is False and "mask_fit" not in plain["instances"]["26003"]
    summary = fuse_sequence_labels(sequence, out, mask_fit=TrackMaskFit(sequence, scene.scene_config()))
    assert summary["instances"]["26003"]["target_frame"] == 2  # the one the masks bear out
    assert summary["mask_fit"] is True and summary["instances"]["26003"]["mask_fit"] > 0.9
    for frame in range(20):
        centre = _true_box(scene.CARS[0], frame)[0]
        fused = read_kitti_labels(label_path(out, sequence.name, frame))
        assert any(np.allclose(o.centre, centre, atol=1e-4) for o in fused), frame


def test_a_finished_folder_is_fused_again_with_the_other_mode(tmp_path):
    sequence = read_kitti360(scene.write_box_scene(tmp_path / "kitti360"), scene.SEQUENCE)
    out = tmp_path / "out"
    assert label_sequence(sequence, out, _fusion_config(), progress=False).labeled == 1
    fusion = out / "fusion" / f"{scene.SEQUENCE}.json"
    assert json.loads(fusion.read_text())["mask_fit"] is False
    config = _fusion_config()
    config = dataclasses.replace(config, robust=dataclasses.replace(config.robust, track_fusion="medoid-masks"))
    summary = label_sequence(sequence, out, config, progress=False)
    assert summary.labeled == 0 and summary.existing == 1 and summary.fused
    assert json.loads(fusion.read_text())["mask_fit"] is True


def test_a_car_most_targets_find_parked_is_parked_in_every_frame(sequence, tmp_path):
    out = tmp_path / "out"
    _write_records(out, sequence, moving_at=(9,))  # 26008 moving in one target of three
    summary = fuse_sequence_labels(sequence, out, moving_vote=0.5)
    assert summary["parked_by_vote"] == [26008]
    for frame in GROUPS[9]:  # target 9's frames get the fused parked box, not the moving one
        far = _by_depth(read_kitti_labels(label_path(out, sequence.name, frame)))[-1]
        assert np.allclose(far.centre, _true_box(scene.CARS[1], frame)[0], atol=1e-4), frame
    _write_records(out, sequence, moving_at=(2, 9))  # moving in two of three: it moves
    summary = fuse_sequence_labels(sequence, out, moving_vote=0.5)
    assert summary["parked_by_vote"] == [] and "26008" not in summary["instances"]
    for frame in GROUPS[9]:
        own = read_kitti_labels(label_path(out, sequence.name, frame, PER_TARGET_LABELS))
        assert _by_depth(read_kitti_labels(label_path(out, sequence.name, frame)))[-1] == _by_depth(own)[-1]


def test_a_folder_fitted_with_other_pose_smoothing_is_not_fused_by_other_poses(tmp_path):
    sequence = read_kitti360(scene.write_box_scene(tmp_path / "kitti360"), scene.SEQUENCE)
    out = tmp_path / "out"
    config = _fusion_config()
    smoothing = dataclasses.replace(config, robust=dataclasses.replace(config.robust, pose_smoothing_frames=3))
    assert label_sequence(sequence, out, smoothing, progress=False).labeled == 1
    assert json.loads(target_record_path(out, scene.SEQUENCE, 9).read_text())["pose_smoothing_frames"] == 3
    with pytest.raises(DataError, match="pose_smoothing_frames=3, but this run smooths the poses with 0"):
        label_sequence(sequence, out, config, progress=False)  # resumed without smoothing
    assert label_sequence(sequence, out, smoothing, progress=False).fused  # the same setting fuses


def _without_car_in_target(out, sequence, target, instance):
    """Target ``target``'s record and own labels as if ``instance`` had no mask in its group."""
    path = target_record_path(out, sequence.name, target)
    record = json.loads(path.read_text())
    keep = [i for i, box in enumerate(record["boxes"]) if box["instance_id"] != instance]
    record["boxes"] = [record["boxes"][i] for i in keep]
    for frame in record["group_frames"]:
        labels = read_kitti_labels(label_path(out, sequence.name, frame, PER_TARGET_LABELS))
        write_kitti_labels(label_path(out, sequence.name, frame, PER_TARGET_LABELS), [labels[i] for i in keep])
        record["label_instance_ids"][str(frame)] = [record["label_instance_ids"][str(frame)][i] for i in keep]
    path.write_text(json.dumps(record))


def _repaint(sequence, frames, instance, value):
    """Give ``instance``'s pixels of ``frames`` the KITTI-360 value ``value`` (another car's id:
    merged into it; 7000, a road value: missed)."""
    from PIL import Image

    for frame in frames:
        path = sequence.frame(frame).instance_path
        values = np.array(Image.open(path))
        values[values == instance] = value
        Image.fromarray(values).save(path)


@pytest.mark.parametrize("merged", [True, False])
def test_merged_fill_labels_a_parked_car_merged_into_a_nearer_ones_mask(sequence, tmp_path, merged):
    out = tmp_path / "out"
    _write_records(out, sequence)
    # Car 26008 has no mask of its own in target 16's frames (13-19): its pixels carry the id of
    # the nearer car 26003 there (merged), or are not a car's at all (missed).
    _without_car_in_target(out, sequence, 16, 26008)
    _repaint(sequence, GROUPS[16], 26008, 26003 if merged else 7000)
    plain = fuse_sequence_labels(sequence, out)
    assert "merged_fill_frames" not in plain
    assert all(len(read_kitti_labels(label_path(out, sequence.name, f))) == 1 for f in GROUPS[16])
    summary = fuse_sequence_labels(sequence, out, merged_fill=0.5)
    filled = list(GROUPS[16]) if merged else []
    assert summary["merged_fill_frames"] == ({"26008": filled} if merged else {})
    for frame in GROUPS[16]:
        labels = _by_depth(read_kitti_labels(label_path(out, sequence.name, frame)))
        assert len(labels) == (2 if merged else 1), frame
        if merged:  # the fused box of targets 2 and 9, carried into the frame
            assert np.allclose(labels[1].centre, _true_box(scene.CARS[1], frame)[0], atol=1e-4)
    # The frames where 26008 has its own labels are unchanged.
    assert all(len(read_kitti_labels(label_path(out, sequence.name, f))) == 2 for f in range(13))
