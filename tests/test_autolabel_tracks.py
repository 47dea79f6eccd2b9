"""Id-switch relinking (vsrd.autolabel.tracks): what it links, what it leaves, and what the
planner and the views then read."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vsrd.autolabel.config import TargetConfig
from vsrd.autolabel.targets import find_targets, visible_ids_by_frame
from vsrd.autolabel.tracks import box_iou, relink_sequence, relinked_ids
from vsrd.conventions import CAR
from vsrd.data.sequence import Frame, Sequence

WIDTH, HEIGHT = 120, 60


@dataclass(frozen=True)
class RectangleMaps:
    """A decoder that paints rectangles: ``frames[f]`` = ((id, x1, y1, x2, y2), ...)."""

    frames: tuple[tuple[tuple[int, int, int, int, int], ...], ...]

    def decode_frame(self, path: Path, image_size: tuple[int, int]):
        ids = np.zeros((image_size[1], image_size[0]), dtype=np.int64)
        for instance_id, x1, y1, x2, y2 in self.frames[int(path.stem)]:
            ids[y1:y2 + 1, x1:x2 + 1] = instance_id
        return ids, {r[0]: CAR for r in self.frames[int(path.stem)]}

    def __call__(self, raw):  # pragma: no cover - decode_frame is used
        raise TypeError


def sequence_of(frames) -> Sequence:
    poses = [np.eye(4) for _ in frames]
    return Sequence(
        name="tracks", intrinsics=np.eye(3), image_size=(WIDTH, HEIGHT),
        frames=[Frame(i, Path(f"/nonexistent/{i}.png"), Path(f"/nonexistent/{i}.png"), poses[i])
                for i in range(len(frames))],
        decode_instances=RectangleMaps(tuple(tuple(f) for f in frames)),
    )


def switching_car(switch_at: int = 4, frames: int = 8, blob_at: int | None = None):
    """A car sliding 2 px per frame, its id 3 until ``switch_at``, then 9; a second car (id 5)
    throughout; optionally a one-frame false blob (id 40)."""
    result = []
    for f in range(frames):
        car = (3 if f < switch_at else 9, 10 + 2 * f, 20, 40 + 2 * f, 45)
        other = (5, 80, 20, 110, 45)
        result.append([car, other] + ([(40, 60, 50, 70, 58)] if f == blob_at else []))
    return result


def test_box_iou_of_inclusive_pixel_boxes():
    assert box_iou((0, 0, 9, 9), (0, 0, 9, 9)) == 1.0
    assert box_iou((0, 0, 9, 9), (20, 0, 29, 9)) == 0.0


def test_a_switch_is_linked_to_the_track_it_broke():
    boxes = {f: {i: (x1, y1, x2, y2) for i, x1, y1, x2, y2 in row}
             for f, row in enumerate(switching_car())}
    assert relinked_ids(boxes, max_gap=1, min_iou=0.5) == {9: 3}
    assert relinked_ids(boxes, max_gap=0, min_iou=0.5) == {}  # off


def test_no_link_across_a_longer_gap_nor_between_distant_boxes_nor_to_one_frame_ids():
    rows = switching_car()
    gapped = {f: {i: b[1:] for b in row for i in [b[0]]} for f, row in enumerate(rows)}
    for f in (4, 5, 6):  # the new id starts 4 frames after the old one ended
        gapped[f] = {i: b for i, b in gapped[f].items() if i != 9}
    assert relinked_ids(gapped, max_gap=2, min_iou=0.3) == {}
    moved = {f: {i: ((b[0] + 60, b[1], b[2] + 60, b[3]) if i == 9 else b) for i, b in row.items()}
             for f, row in enumerate({f: {b[0]: b[1:] for b in row} for f, row in enumerate(rows)}.values())}
    assert 9 not in relinked_ids(moved, max_gap=2, min_iou=0.3)
    blob = {0: {1: (0, 0, 9, 9)}, 1: {1: (0, 0, 9, 9)}, 2: {2: (0, 0, 9, 9)}, 3: {}}
    assert relinked_ids(blob, max_gap=2, min_iou=0.3) == {}  # id 2: one frame only


def test_relinked_sequence_reads_one_id_and_plans_one_group(caplog):
    sequence = sequence_of(switching_car(blob_at=6))
    config = TargetConfig(min_mask_area=1, min_box_side=1, num_sources=2, covisibility=0.5)
    before = visible_ids_by_frame(sequence, config)
    assert before[5] == (5, 9)
    with caplog.at_level(logging.WARNING):
        relinked = relink_sequence(sequence, CAR, max_gap=2, min_iou=0.3)
    assert "id switch" in caplog.text
    after = visible_ids_by_frame(relinked, config)
    assert after[5] == (3, 5) and after[2] == (3, 5) and after[6] == (3, 5, 40)
    mask = relinked.instances(5, CAR)[3].mask
    assert mask[20:46, 20:51].all() and mask.sum() == 26 * 31  # the car's pixels, renamed
    targets_before, _ = find_targets(before, config, "tracks", min_track_frames=3)
    targets_after, _ = find_targets(after, config, "tracks", min_track_frames=3)
    assert len(targets_before) == 2 and len(targets_after) == 1
    assert targets_after[0].group_frames == tuple(range(8))
    assert relink_sequence(sequence, CAR, max_gap=0, min_iou=0.3) is sequence


def test_relinking_finds_nothing_on_exact_tracks():
    rows = [[(3, 10 + 2 * f, 20, 40 + 2 * f, 45), (5, 80, 20, 110, 45)] for f in range(6)]
    sequence = sequence_of(rows)
    assert relink_sequence(sequence, CAR, max_gap=3, min_iou=0.3) is sequence


def parked_pair(merge_at: int = 3, frames: int = 7):
    """A near car (id 3) and, touching it, a farther one (id 4) sliding along; in frame
    ``merge_at`` the far car's pixels come out under the near car's id (a merged mask)."""
    result = []
    for f in range(frames):
        near = (3, 10 + 2 * f, 20, 40 + 2 * f, 50)
        far = (4, 41 + 2 * f, 24, 60 + 2 * f, 44)
        if f == merge_at:
            result.append([(3, *far[1:]), near])  # the far car's pixels under the near id
        else:
            result.append([far, near])
    return result


def test_merge_repairs_find_the_merged_frame_only():
    from vsrd.autolabel.tracks import merge_repairs

    boxes = {}
    for f, row in enumerate(parked_pair()):
        sequence_row = {}
        for instance_id, x1, y1, x2, y2 in row:
            box = sequence_row.get(instance_id)
            sequence_row[instance_id] = (x1, y1, x2, y2) if box is None else (
                min(box[0], x1), min(box[1], y1), max(box[2], x2), max(box[3], y2))
        boxes[f] = sequence_row
    repairs = merge_repairs(boxes, max_gap=2)
    assert list(repairs) == [3]
    (absorber, absorbed, lost, own), = repairs[3]
    assert (absorber, absorbed) == (3, 4)
    assert lost == (47.0, 24.0, 66.0, 44.0) and own == (16.0, 20.0, 46.0, 50.0)
    assert merge_repairs(boxes, max_gap=0) == {}
    unmerged = {f: row for f, row in boxes.items() if f != 3}
    assert merge_repairs(unmerged, max_gap=2) == {}  # a car simply leaving: no repair


def test_a_split_merge_gives_the_far_car_its_pixels_back_and_the_group_its_label(caplog):
    sequence = sequence_of(parked_pair())
    config = TargetConfig(min_mask_area=1, min_box_side=1, num_sources=2, covisibility=0.5)
    before = visible_ids_by_frame(sequence, config)
    assert before[3] == (3,)
    with caplog.at_level(logging.WARNING):
        repaired = relink_sequence(sequence, CAR, max_gap=0, min_iou=0.3, merge_max_gap=2)
    assert "merged neighbours split" in caplog.text
    near, far = repaired.instances(3, CAR)[3], repaired.instances(3, CAR)[4]
    assert far.box2d == (47.0, 24.0, 66.0, 44.0)  # the far car's true box in that frame
    assert near.box2d == (16.0, 20.0, 46.0, 50.0)  # the near car's own box again
    assert not (near.mask & far.mask).any()
    after = visible_ids_by_frame(repaired, config)
    targets, _ = find_targets(after, config, "tracks")
    assert [t.group_frames for t in targets] == [tuple(range(7))]
    assert all(t.instance_ids == (3, 4) for t in targets)


def test_a_split_piece_is_joined_back_to_its_car():
    rows = []
    for f in range(6):
        x1, x2 = 10 + 2 * f, 40 + 2 * f
        if f == 3:  # cut at a column: the right part under a one-frame id
            rows.append([(3, x1, 20, 25 + 2 * f, 45), (50, 26 + 2 * f, 20, x2, 45), (5, 80, 20, 110, 45)])
        else:
            rows.append([(3, x1, 20, x2, 45), (5, 80, 20, 110, 45)])
    sequence = sequence_of(rows)
    joined = relink_sequence(sequence, CAR, max_gap=0, min_iou=0.3, split_max_gap=2)
    car = joined.instances(3, CAR)
    assert 50 not in car and car[3].box2d == (16.0, 20.0, 46.0, 45.0)
    assert relink_sequence(sequence, CAR, max_gap=0, min_iou=0.3) is sequence  # off


def test_a_one_frame_blob_beside_a_car_is_not_joined_to_it():
    rows = [[(3, 10 + 2 * f, 20, 40 + 2 * f, 45)] + ([(50, 60, 20, 75, 45)] if f == 3 else [])
            for f in range(6)]
    sequence = sequence_of(rows)
    assert relink_sequence(sequence, CAR, max_gap=0, min_iou=0.3, split_max_gap=2) is sequence


def test_with_the_robust_preset_no_group_is_lost_to_a_spurious_id_a_split_or_a_switch():
    import dataclasses

    from vsrd.autolabel.config import robust_preset
    from vsrd.autolabel.run import plan_targets

    rows = []
    for f in range(8):
        car_id = 3 if f < 5 else 9  # an id switch at frame 5
        x1, x2 = 10 + 2 * f, 40 + 2 * f
        row = [(car_id, x1, 20, x2, 45), (5, 80, 20, 110, 45)]
        if f == 2:  # a split: the right part of the car under a one-frame id
            row = [(3, x1, 20, 25 + 2 * f, 45), (60, 26 + 2 * f, 20, x2, 45), (5, 80, 20, 110, 45)]
        if f == 6:  # a one-frame false blob
            row.append((70, 60, 50, 70, 58))
        rows.append(row)
    sequence = sequence_of(rows)
    config = robust_preset()
    config = dataclasses.replace(config, targets=dataclasses.replace(
        config.targets, min_mask_area=1, min_box_side=1, num_sources=2, covisibility=0.5))
    targets, skipped = plan_targets(sequence, config)
    assert not skipped
    assert [t.group_frames for t in targets] == [tuple(range(8))]
    assert targets[0].instance_ids == (3, 5)
    released = dataclasses.replace(config, robust=dataclasses.replace(
        config.robust, relink_max_gap=0, split_max_gap=0, min_track_frames=1))
    assert len(plan_targets(sequence, released)[0]) > 1  # the released rule splits the group
