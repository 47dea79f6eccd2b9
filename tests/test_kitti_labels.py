"""KITTI label I/O: round trip, scores, errors naming file and line."""

import numpy as np
import pytest

from vsrd.data.kitti_labels import (
    LabelFormatError,
    kitti_object_from_box,
    parse_kitti_line,
    read_kitti_labels,
    write_kitti_labels,
)


def test_round_trip_with_and_without_score(tmp_path):
    objects = [
        kitti_object_from_box(np.array([1.0, 1.2, 20.0]), np.array([4.2, 1.5, 1.8]), -1.4, (10, 20, 110, 80)),
        kitti_object_from_box(np.array([-3.0, 1.0, 9.0]), np.array([3.9, 1.6, 1.7]), 0.2, (1, 2, 3, 4), score=0.83),
    ]
    path = tmp_path / "sub" / "000001.txt"
    write_kitti_labels(path, objects)
    back = read_kitti_labels(path)
    assert [o.score for o in back] == [None, pytest.approx(0.83)]
    for a, b in zip(objects, back):
        np.testing.assert_allclose(a.location, b.location, atol=1e-6)
        np.testing.assert_allclose(a.dimensions, b.dimensions, atol=1e-6)
        assert a.rotation_y == pytest.approx(b.rotation_y, abs=1e-6)
    assert not list(path.parent.glob("*.tmp"))  # atomic write leaves no temporary file


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 10", "expected 15 or 16 columns, found 14"),
        ("Car 0 0 0 1 2 3 4 1.5 1.8 four 0 1 10 0", "non-numeric"),
        ("Car 0 0 0 1 2 3 4 1.5 0 4.0 0 1 10 0", "non-positive size"),
        ("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 nan 10 0", "NaN"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path, line, message):
    path = tmp_path / "bad.txt"
    path.write_text("Car 0 0 0 1 2 3 4 1.5 1.8 4.0 0 1 10 0\n" + line + "\n")
    with pytest.raises(LabelFormatError, match=rf"bad.txt:2: {message}"):
        read_kitti_labels(path)


def test_dontcare_with_kitti_placeholder_sizes_is_read():
    obj = parse_kitti_line("DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10")
    assert obj.type == "DontCare" and obj.box2d[0] == pytest.approx(503.89)


def test_empty_file_has_no_objects(tmp_path):
    (tmp_path / "empty.txt").write_text("")
    assert read_kitti_labels(tmp_path / "empty.txt") == []
    with pytest.raises(FileNotFoundError, match="absent.txt"):
        read_kitti_labels(tmp_path / "absent.txt")
