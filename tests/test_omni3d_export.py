"""``vsrd export``: Omni3D JSON of KITTI labels, its conventions, and the round trip back."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import kitti360_fixture as fixture
from vsrd import geometry
from vsrd.cli import main
from vsrd.data.kitti_labels import kitti_object_from_box, read_kitti_labels, write_kitti_labels
from vsrd.data.omni3d import omni3d_annotation, omni3d_corners, read_omni3d


def _label(centre, size_lhw, yaw, box2d=(10.0, 20.0, 60.0, 70.0), score=0.75):
    return kitti_object_from_box(np.array(centre), np.array(size_lhw), yaw, box2d, score=score)


def test_r_cam_is_r_y_and_its_first_column_is_the_heading():
    # yaw -pi/2: heading along camera +z (forward). Size (l, h, w) = (4, 1.5, 1.8).
    obj = _label((1.0, 1.2, 15.0), (4.0, 1.5, 1.8), -math.pi / 2)
    annotation = omni3d_annotation(obj, 1, 1, fixture.INTRINSICS)
    rotation = np.array(annotation["R_cam"])
    np.testing.assert_allclose(rotation[:, 0], [0.0, 0.0, 1.0], atol=1e-12)  # length axis = heading
    np.testing.assert_allclose(rotation[:, 1], [0.0, 1.0, 0.0], atol=1e-12)  # height axis = down
    np.testing.assert_allclose(annotation["dimensions"], [1.8, 1.5, 4.0])  # [w, h, l], not [l, h, w]
    # center_cam is the box centre, not KITTI's bottom-face location (y + h/2).
    np.testing.assert_allclose(annotation["center_cam"], [1.0, 1.2, 15.0], atol=1e-6)
    assert obj.location[1] == pytest.approx(1.2 + 0.75)
    corners = np.array(annotation["bbox3D_cam"])
    # Omni3D's v0 = (-l/2, -h/2, -w/2) in local axes: behind (z - l/2), top (y - h/2), right.
    np.testing.assert_allclose(corners[0], [1.0 + 0.9, 1.2 - 0.75, 15.0 - 2.0], atol=1e-6)


def test_corners_are_the_same_cuboid_as_vsrds():
    rng = np.random.default_rng(0)
    for _ in range(20):
        centre, size = rng.uniform(-10, 10, 3), rng.uniform(0.5, 5, 3)
        yaw = float(rng.uniform(-math.pi, math.pi))
        ours = geometry.box_corners(torch.tensor(centre), torch.tensor(size),
                                    torch.tensor(yaw, dtype=torch.float64)).numpy()
        omni = omni3d_corners(centre, size, yaw)
        assert sorted(map(tuple, np.round(ours, 9))) == sorted(map(tuple, np.round(omni, 9)))


def test_projected_box_matches_the_projection_of_a_box_inside_the_image():
    centre, size, yaw = fixture.car_in_camera(2)
    obj = _label(centre, size, yaw)
    annotation = omni3d_annotation(obj, 1, 1, fixture.INTRINSICS)
    np.testing.assert_allclose(annotation["bbox2D_proj"], fixture.projected_box(2), atol=1e-6)
    assert annotation["behind_camera"] is False
    behind = omni3d_annotation(_label((0.0, 1.0, 1.0), (4.0, 1.5, 1.8), -math.pi / 2), 2, 1,
                              fixture.INTRINSICS)
    assert behind["behind_camera"] is True and behind["bbox2D_proj"] == [-1, -1, -1, -1]


def test_export_then_read_back_gives_the_same_kitti_objects(tmp_path):
    root = fixture.write_sequence(tmp_path / "kitti360")
    labels = tmp_path / "autolabel" / "labels" / fixture.SEQUENCE
    rng = np.random.default_rng(1)
    written = {}
    for frame in fixture.FRAMES:
        objects = [
            _label(rng.uniform([-5, 0.5, 5], [5, 2, 40]), rng.uniform([3, 1.3, 1.5], [5, 1.8, 2]),
                   float(rng.uniform(-math.pi, math.pi)),
                   (float(rng.uniform(0, 50)), 5.0, 150.0, 90.0),
                   score=float(rng.uniform()))
            for _ in range(frame % 3)  # frames with 0, 1 and 2 objects
        ]
        write_kitti_labels(labels / f"{frame:010d}.txt", objects)
        written[frame] = read_kitti_labels(labels / f"{frame:010d}.txt")
    out = tmp_path / "omni3d.json"
    main(["export", "--root", str(root), "--sequence", fixture.SEQUENCE,
          "--labels", str(tmp_path / "autolabel"), "--out", str(out)])
    document = json.loads(out.read_text())
    assert len(document["images"]) == 5 and len(document["annotations"]) == 0 + 1 + 2 + 0 + 1
    image = document["images"][2]
    assert image["frame"] == 2 and image["width"] == fixture.WIDTH and image["height"] == fixture.HEIGHT
    np.testing.assert_allclose(image["K"], fixture.INTRINSICS)
    assert (root / image["file_path"]).is_file()  # relative to --root
    back = read_omni3d(out)
    assert set(back) == {(fixture.SEQUENCE, frame) for frame in fixture.FRAMES}
    for frame, objects in written.items():
        again = back[(fixture.SEQUENCE, frame)]
        assert len(again) == len(objects)
        for a, b in zip(objects, again):
            assert a.type == b.type and a.occlusion == b.occlusion
            np.testing.assert_allclose(a.location, b.location, atol=1e-9)
            np.testing.assert_allclose(a.dimensions, b.dimensions, atol=1e-9)
            np.testing.assert_allclose(a.box2d, b.box2d, atol=1e-9)
            for angle_a, angle_b in ((a.rotation_y, b.rotation_y), (a.alpha, b.alpha)):
                assert math.remainder(angle_a - angle_b, 2 * math.pi) == pytest.approx(0, abs=1e-6)
            assert a.score == pytest.approx(b.score) and a.truncation == pytest.approx(b.truncation)


def test_export_of_a_missing_label_folder_is_a_clear_error(tmp_path, capsys):
    root = fixture.write_sequence(tmp_path / "kitti360")
    with pytest.raises(SystemExit):
        main(["export", "--root", str(root), "--sequence", fixture.SEQUENCE,
              "--labels", str(tmp_path / "nothing"), "--out", str(tmp_path / "o.json")])
    assert "no label files" in capsys.readouterr().err
