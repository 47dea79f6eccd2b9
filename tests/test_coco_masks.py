"""COCO-style ``instances.json`` in the plain folder layout: same labels as the PNG layout, errors.

The box scene of ``test_autolabel_optimize`` is written twice as a plain folder: once with
16-bit instance PNGs, once with ``instances.json`` holding each car's *whole* silhouette (RLE,
compressed and uncompressed) ordered far to near, the far car's leaking over the near one, so
that "later wins" must reproduce the PNGs' occlusions pixel for pixel.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

import test_autolabel_optimize as scene
from test_autolabel_optimize import one_thread  # noqa: F401  (autouse fixture)
from vsrd import geometry
from vsrd.autolabel.run import label_sequence
from vsrd.data.folder import open_sequence
from vsrd.data.sequence import DataError

coco_mask = pytest.importorskip("pycocotools.mask")


def car_silhouette(car, frame: int) -> np.ndarray:
    """(H, W) bool: the filled hull of one car's projected box, ignoring the other car."""
    centre, size, yaw = scene.car_in_camera(car, frame)
    corners = geometry.box_corners(torch.tensor(centre), torch.tensor(size),
                                   torch.tensor(yaw, dtype=torch.float64))
    pixels = geometry.project_points(corners, torch.tensor(scene.INTRINSICS)).numpy()
    canvas = np.zeros((scene.HEIGHT, scene.WIDTH), np.uint8)
    cv2.fillConvexPoly(canvas, cv2.convexHull(np.round(pixels).astype(np.int32)), 1)
    return canvas.astype(bool)


def uncompressed_rle(mask: np.ndarray) -> dict:
    """COCO uncompressed RLE: run lengths over the column-major pixels, starting with zeros."""
    flat = mask.flatten(order="F")
    bounds = np.concatenate([[0], np.flatnonzero(flat[1:] != flat[:-1]) + 1, [flat.size]])
    counts = np.diff(bounds).tolist()
    return {"size": list(mask.shape), "counts": ([0] if flat[0] else []) + counts}


def compressed_rle(mask: np.ndarray) -> dict:
    rle = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": list(rle["size"]), "counts": rle["counts"].decode("ascii")}


def write_common(root: Path) -> None:
    root.mkdir(parents=True)
    (root / "intrinsics.txt").write_text(" ".join(map(str, scene.INTRINSICS.ravel())) + "\n")
    (root / "poses.txt").write_text("".join(
        f"{f} " + " ".join(f"{v:.12e}" for v in scene.camera_to_world(f).ravel()) + "\n"
        for f in range(scene.NUM_FRAMES)
    ))
    (root / "images").mkdir()
    for frame in range(scene.NUM_FRAMES):
        Image.fromarray(np.full((scene.HEIGHT, scene.WIDTH, 3), 90, np.uint8)).save(
            root / "images" / f"{frame:06d}.png")


def write_png_folder(root: Path) -> Path:
    write_common(root)
    (root / "instances").mkdir()
    for frame in range(scene.NUM_FRAMES):
        values = scene.instance_map(frame).astype(np.int64)
        ids = np.where(values >= 26000, values - 26000, 0).astype(np.uint16)
        Image.fromarray(ids).save(root / "instances" / f"{frame:06d}.png")
    return root


def coco_document() -> tuple[dict, int]:
    """The scene as COCO annotations, and how many pixels the cars' silhouettes share."""
    images, annotations, shared = [], [], 0
    for frame in range(scene.NUM_FRAMES):
        image_id = 100 + frame  # ids unrelated to frames: the reader must use "frame"
        images.append({"id": image_id, "file_name": f"{frame:06d}.png", "frame": frame,
                       "width": scene.WIDTH, "height": scene.HEIGHT})
        far_to_near = sorted(scene.CARS, key=lambda car: -scene.car_in_camera(car, frame)[0][2])
        masks = [car_silhouette(car, frame) for car in far_to_near]
        # A sloppy segmenter: the far car's mask leaks over the whole near car, which the near
        # car's later annotation must paint back.
        masks[0] = masks[0] | masks[1]
        shared += int(np.logical_and(*masks).sum())
        for car, mask in zip(far_to_near, masks):
            if not mask.any():
                continue
            encode = compressed_rle if frame % 2 else uncompressed_rle
            track = {"track_id": car[0]} if frame < 10 else {"instance_id": car[0]}
            annotations.append({"id": len(annotations) + 1, "image_id": image_id, "category_id": 3,
                                "segmentation": encode(mask), **track})
    document = {"images": images, "annotations": annotations,
                "categories": [{"id": 3, "name": "car"}, {"id": 1, "name": "person"}]}
    return document, shared


def write_coco_folder(root: Path, document: dict) -> Path:
    write_common(root)
    (root / "instances.json").write_text(json.dumps(document))
    return root


def test_json_and_png_layouts_give_identical_instance_maps_and_labels(tmp_path):
    png = open_sequence(write_png_folder(tmp_path / "png" / "street"))
    document, shared = coco_document()
    assert shared > 0  # the cars overlap somewhere: the painting order is exercised
    coco = open_sequence(write_coco_folder(tmp_path / "coco" / "street", document))
    assert coco.frame_indices == png.frame_indices == list(range(scene.NUM_FRAMES))
    assert coco.image_size == png.image_size
    for frame in png.frame_indices:
        png_ids, png_classes = png.instance_ids(frame)
        coco_ids, coco_classes = coco.instance_ids(frame)
        np.testing.assert_array_equal(coco_ids, png_ids)
        assert coco_classes == png_classes
    config = scene.scene_config().with_steps(4)
    label_sequence(png, tmp_path / "out_png", config, progress=False)
    label_sequence(coco, tmp_path / "out_coco", config, progress=False)
    png_labels = sorted((tmp_path / "out_png" / "labels" / "street").glob("*.txt"))
    coco_labels = sorted((tmp_path / "out_coco" / "labels" / "street").glob("*.txt"))
    assert [p.name for p in png_labels] == [p.name for p in coco_labels] and len(png_labels) == 20
    assert any(p.read_text() for p in png_labels)
    for a, b in zip(png_labels, coco_labels):
        assert a.read_text() == b.read_text(), a.name


def test_polygons_follow_coco_pixel_coordinates_and_later_annotations_win(tmp_path):
    document = {
        "images": [{"id": 1, "file_name": "000004.png", "width": 12, "height": 8}],
        "categories": [{"id": 1, "name": "Car"}, {"id": 2, "name": "truck"}],
        "annotations": [
            # Covers columns 1..5, rows 2..4 (pixel (0, 0) spans [0, 1] x [0, 1]).
            {"id": 1, "image_id": 1, "category_id": 1, "track_id": 7,
             "segmentation": [[1, 2, 6, 2, 6, 5, 1, 5]]},
            # Later: columns 4..8, rows 3..6, painted over track 7; two polygons of one object.
            {"id": 2, "image_id": 1, "category_id": 2, "track_id": 9,
             "segmentation": [[4, 3, 9, 3, 9, 5, 4, 5], [4, 5, 9, 5, 9, 7, 4, 7]]},
        ],
    }
    root = write_minimal_folder(tmp_path / "poly", document, frames=(4,), size=(12, 8))
    sequence = open_sequence(root)
    ids, classes = sequence.instance_ids(4)
    expected = np.zeros((8, 12), np.int64)
    expected[2:5, 1:6] = 7
    expected[3:7, 4:9] = 9
    np.testing.assert_array_equal(ids, expected)
    assert classes == {7: "Car", 9: "truck"}
    assert list(sequence.instances(4)) == [7]  # Car only by default
    assert sequence.instances(4)[7].box2d == (1.0, 2.0, 5.0, 4.0)


def write_minimal_folder(root: Path, document: dict, frames=(0,), size=(12, 8)) -> Path:
    root.mkdir(parents=True)
    (root / "intrinsics.txt").write_text("10 0 6 0 10 4 0 0 1\n")
    (root / "poses.txt").write_text("".join(
        f"{f} " + " ".join(map(str, np.eye(4).ravel())) + "\n" for f in frames))
    (root / "images").mkdir()
    (root / "instances.json").write_text(json.dumps(document))
    return root


def _one_image(**annotation) -> dict:
    base = {"id": 5, "image_id": 1, "category_id": 1, "track_id": 3,
            "segmentation": [[1, 1, 4, 1, 4, 4, 1, 4]]}
    return {"images": [{"id": 1, "file_name": "000000.png", "frame": 0, "width": 12, "height": 8}],
            "categories": [{"id": 1, "name": "car"}],
            "annotations": [{**base, **annotation}]}


@pytest.mark.parametrize("change, message", [
    ({"image_id": 42}, r"annotation 5: unknown image_id 42"),
    ({"segmentation": [[1, 1, 30, 1, 30, 4]]}, r"annotation 5: polygon .* outside the 12x8 image"),
    ({"segmentation": {"size": [16, 24], "counts": "PPYo1"}},
     r"annotation 5: RLE size \[16, 24\] .* outside the 12x8 image"),
    ({"track_id": 0}, r"annotation 5: needs a positive integer 'track_id'"),
    ({"category_id": 8}, r"annotation 5: unknown category_id 8"),
    ({"segmentation": None}, r"annotation 5: 'segmentation' must be"),
])
def test_bad_annotations_name_the_file_and_annotation(tmp_path, change, message):
    root = write_minimal_folder(tmp_path / "bad", _one_image(**change))
    with pytest.raises(DataError, match=r"instances\.json: " + message):
        open_sequence(root)


def test_a_track_id_used_twice_in_one_frame_is_an_error(tmp_path):
    document = _one_image()
    document["annotations"].append({**document["annotations"][0], "id": 6,
                                    "segmentation": [[6, 1, 9, 1, 9, 4, 6, 4]]})
    root = write_minimal_folder(tmp_path / "twice", document)
    with pytest.raises(DataError, match=r"image '000000.png' \(frame 0\): track id 3 is used by "
                                        r"annotations 5 and 6"):
        open_sequence(root)


def test_both_mask_layouts_at_once_is_an_error(tmp_path):
    root = write_minimal_folder(tmp_path / "both", _one_image())
    (root / "instances").mkdir()
    with pytest.raises(DataError, match="both instances/ and instances.json"):
        open_sequence(root)


def test_images_without_frame_use_their_file_name_and_listed_empty_frames_are_kept(tmp_path):
    document = _one_image()
    document["images"][0].pop("frame")
    document["images"][0]["file_name"] = "images/000002.png"
    document["images"].append({"id": 2, "file_name": "000003.png", "width": 12, "height": 8})
    document["annotations"][0]["image_id"] = 1
    root = write_minimal_folder(tmp_path / "names", document, frames=(2, 3))
    sequence = open_sequence(root)
    assert sequence.frame_indices == [2, 3]
    assert list(sequence.instances(2)) == [3] and sequence.instances(3) == {}
    assert math.isclose(sequence.instances(2)[3].area, 9)
