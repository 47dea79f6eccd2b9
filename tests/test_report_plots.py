"""Bird's-eye view, diagnostics and the target-record reader."""

import json

import numpy as np
import pytest

from vsrd.data.sequence import DataError
from vsrd.report.bev import BevStyle, draw_bev, footprint, heading_segment
from vsrd.report.boxes import DrawnBox
from vsrd.report.diagnostics import DiagnosticsStyle, draw_diagnostics, loss_series
from vsrd.report.overlay import BoxLayer
from vsrd.report.records import read_target_record

RED = (235, 40, 40)


def _record_data() -> dict:
    return {
        "sequence": "seq", "target_frame": 7, "group_frames": [6, 7, 8], "source_frames": [2, 12],
        "instance_ids": [26001, 26002], "aligned_to_camera": np.eye(3).tolist(),
        "boxes": [
            {"instance_id": i, "centre": [1.0 * i % 5, 0.8, 10.0], "size_lhw": [4.0, 1.5, 1.8], "yaw": 0.1,
             "confidence": c, "centre_camera": [1.0, 0.8, 10.0], "yaw_camera": 0.1}
            for i, c in ((26001, 0.9), (26002, 0.4))
        ],
        "loss_history": [{"step": s, "total": 2.0 / (s + 1), "projection": 1.0 / (s + 1), "silhouette": 0.5,
                          "eikonal": float("nan") if s == 0 else 0.01} for s in range(0, 100, 10)],
        "steps": 100, "seconds": 3.0, "preset": "paper", "config": {"lr": 0.01},
    }


def _write(tmp_path, data) -> object:
    path = tmp_path / "0000000007.json"
    path.write_text(json.dumps(data))
    return path


def test_footprint_and_heading_follow_the_conventions():
    box = DrawnBox(np.array([1.0, 0.0, 10.0]), np.array([4.0, 1.5, 2.0]), 0.0)
    corners = footprint(box)
    np.testing.assert_allclose(corners, [[3, 11], [3, 9], [-1, 9], [-1, 11]])
    np.testing.assert_allclose(heading_segment(box), [[1, 10], [3, 10]])  # yaw 0 faces +x
    forward = DrawnBox(box.centre, box.size_lhw, -np.pi / 2)
    np.testing.assert_allclose(heading_segment(forward), [[1, 10], [1, 12]], atol=1e-12)  # +z


def test_bev_has_the_configured_size_and_draws_the_layers():
    style = BevStyle(size_inches=(3.0, 2.5), dpi=80)
    truth = BoxLayer("ground truth", RED, [DrawnBox(np.array([2.0, 0.8, 15.0]), np.array([4.0, 1.5, 1.8]), 0.3)])
    pseudo = BoxLayer("pseudo", (40, 200, 60), [DrawnBox(np.array([2.5, 0.8, 16.0]), np.array([4.0, 1.5, 1.8]), 0.3, 0.8)])
    path = np.array([[0.0, 0.0, -2.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]])
    picture = draw_bev([truth, pseudo], path, "test", style)
    assert picture.shape == (200, 240, 3) and picture.dtype == np.uint8
    reddish = (picture[..., 0] > 200) & (picture[..., 1] < 80) & (picture[..., 2] < 80)
    assert reddish.sum() > 20
    empty = draw_bev([], None, "", style)
    assert empty.shape == (200, 240, 3)
    assert not ((empty[..., 0] > 200) & (empty[..., 1] < 80) & (empty[..., 2] < 80)).any()


def test_record_is_read_with_its_boxes_and_history(tmp_path):
    record = read_target_record(_write(tmp_path, _record_data()))
    assert record.target_frame == 7 and record.group_frames == [6, 7, 8]
    assert [box.instance_id for box in record.boxes] == [26001, 26002]
    assert record.mean_confidence == pytest.approx(0.65)
    drawn = record.boxes[0].in_camera()
    np.testing.assert_allclose(drawn.centre, [1.0, 0.8, 10.0])
    assert drawn.score == 0.9 and drawn.instance_id == 26001
    assert len(record.loss_history) == 10 and record.preset == "paper"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d["boxes"][1].update(centre=[0.0, float("nan"), 1.0]), r"boxes\[1\]\.centre"),
        (lambda d: d.pop("target_frame"), "target_frame"),
        (lambda d: d.update(aligned_to_camera=[[1, 0], [0, 1]]), "aligned_to_camera"),
    ],
)
def test_malformed_records_name_the_file_and_field(tmp_path, change, message):
    data = _record_data()
    change(data)
    path = _write(tmp_path, data)
    with pytest.raises(DataError, match=message) as error:
        read_target_record(path)
    assert str(path) in str(error.value)


def test_unreadable_and_missing_records(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(DataError, match="bad.json"):
        read_target_record(path)
    with pytest.raises(DataError, match="missing"):
        read_target_record(tmp_path / "absent.json")


def test_loss_series_drop_non_finite_values_and_absent_terms():
    history = [{"step": 0, "total": 1.0, "eikonal": float("nan")}, {"step": 5, "total": 0.5, "eikonal": 0.1}]
    series = loss_series(history)
    assert set(series) == {"total", "eikonal"}
    np.testing.assert_array_equal(series["total"][0], [0, 5])
    np.testing.assert_array_equal(series["eikonal"][1], [0.1])


def test_diagnostics_have_the_configured_size(tmp_path):
    record = read_target_record(_write(tmp_path, _record_data()))
    picture = draw_diagnostics(record, DiagnosticsStyle(size_inches=(5.0, 2.0), dpi=60))
    assert picture.shape == (120, 300, 3) and picture.dtype == np.uint8
    empty = read_target_record(_write(tmp_path, {**_record_data(), "loss_history": [], "boxes": []}))
    assert draw_diagnostics(empty, DiagnosticsStyle(size_inches=(5.0, 2.0), dpi=60)).shape == (120, 300, 3)


def test_animation_has_every_frame_at_the_scaled_size(tmp_path):
    from PIL import Image

    from vsrd.report.animation import AnimationConfig, write_animation

    pictures = [np.full((40, 60, 3), value, dtype=np.uint8) for value in (0, 120, 250)]
    path = write_animation(pictures, tmp_path / "a.webp", AnimationConfig(scale=0.5, frames_per_second=4))
    animation = Image.open(path)
    assert animation.n_frames == 3 and animation.size == (30, 20)
    animation.seek(1)
    assert abs(int(np.asarray(animation.convert("RGB")).mean()) - 120) <= 3
    with pytest.raises(ValueError, match="differ"):
        write_animation([pictures[0], np.zeros((10, 10, 3), np.uint8)], tmp_path / "b.webp", AnimationConfig())
    with pytest.raises(ValueError, match="at least one"):
        write_animation([], tmp_path / "c.webp", AnimationConfig())


def test_loss_curves_leave_out_terms_while_switched_off():
    from vsrd.report.diagnostics import loss_curves

    history = [{"step": s, "total": 1.0, "eikonal": 0.0 if s < 20 else 0.01, "silhouette": 0.0} for s in (0, 10, 20, 30)]
    curves = {label: (steps, values) for label, steps, values in loss_curves(history)}
    assert set(curves) == {"total", "eikonal", "silhouette (off)"}
    np.testing.assert_array_equal(curves["eikonal"][0], [20, 30])
    assert len(curves["silhouette (off)"][0]) == 0


def test_bev_draws_moving_car_tracks_and_the_record_reads_them(tmp_path):
    style = BevStyle(size_inches=(3.0, 2.5), dpi=80)
    track = np.array([[5.0, 0.8, 10.0 + 2.0 * k] for k in range(8)])
    without = draw_bev([], None, "", style)
    with_track = draw_bev([], None, "", style, tracks=[track])
    # tab:red is (214, 39, 40): present only where a track was drawn.
    red = lambda p: ((p[..., 0] > 180) & (p[..., 1] < 90) & (p[..., 2] < 90)).sum()  # noqa: E731
    assert red(with_track) > 10 and red(without) == 0
    data = _record_data()
    data["boxes"][0].update(moving=True, speed=8.0, heading=0.1, yaw_rate=0.0,
                            track_camera=track.tolist())
    record = read_target_record(_write(tmp_path, data))
    assert record.boxes[0].moving and not record.boxes[1].moving
    np.testing.assert_allclose(record.boxes[0].track_camera, track)
    assert record.boxes[1].track_camera is None
