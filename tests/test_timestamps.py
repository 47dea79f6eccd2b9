"""Frame timestamps: ``vsrd synth`` writes KITTI-360's timestamps.txt at 10 Hz, both readers fill
Frame.timestamp from their layout's file, and malformed files are clear errors (file and line)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import kitti360_fixture as fixture
from vsrd.data import kitti360_layout as layout
from vsrd.data.folder import read_folder
from vsrd.data.kitti360 import read_kitti360
from vsrd.data.sequence import DataError
from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.data.timestamps import format_kitti360_timestamp, parse_kitti360_timestamp


def test_kitti360_timestamp_text_round_trips() -> None:
    assert format_kitti360_timestamp(1369730762_904266856) == "2013-05-28 08:46:02.904266856"
    seconds = parse_kitti360_timestamp("2013-05-28 08:46:02.904266856")
    assert seconds == pytest.approx(1369730762.904266856, abs=1e-6)
    assert parse_kitti360_timestamp("2013-05-28 08:46:03") == pytest.approx(1369730763.0)
    for bad in ("2013-05-28T08:46:02.9", "08:46:02.904266856", "2013-05-28 08:46:02.9042668561", "nan"):
        with pytest.raises(ValueError):
            parse_kitti360_timestamp(bad)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth_time")
    generate_sequence(root, SynthConfig(frames=3, parked_cars=2, moving_cars=0, half_resolution=True,
                                        progress=False, sequence_number=2))
    return root


def test_synth_writes_kitti360_timestamps_at_10_hz(synthetic: Path) -> None:
    name = layout.sequence_name(2)
    lines = layout.timestamps_path(synthetic, name).read_text().splitlines()
    assert lines == ["2013-05-28 08:02:00.000000000", "2013-05-28 08:02:00.100000000", "2013-05-28 08:02:00.200000000"]
    sequence = read_kitti360(synthetic, name)
    times = [sequence.timestamp(index) for index in sequence.frame_indices]
    assert all(frame.timestamp is not None for frame in sequence.frames)  # recorded, not the fallback
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-6)
    assert times[0] == pytest.approx(parse_kitti360_timestamp(lines[0]))


def _kitti360_copy(source: Path, target: Path) -> Path:
    shutil.copytree(source, target)
    return layout.timestamps_path(target, layout.sequence_name(2))


@pytest.mark.parametrize(("text", "message"), [
    ("2013-05-28 08:02:00.0\n2013-05-28 08:02:00,1\n2013-05-28 08:02:00.2\n", r"timestamps.txt:2: malformed"),
    ("2013-05-28 08:02:00.0\n\n2013-05-28 08:02:00.2\n", r"timestamps.txt:2: malformed"),
    ("2013-05-28 08:02:00.0\n2013-05-28 08:02:00.1\n", r"no timestamp for frame\(s\) \[2\]"),
    ("2013-05-28 08:02:00.0\n2013-05-28 08:02:00.2\n2013-05-28 08:02:00.1\n", r"must increase"),
])
def test_a_malformed_kitti360_timestamps_file_is_a_clear_error(synthetic, tmp_path, text, message) -> None:
    path = _kitti360_copy(synthetic, tmp_path / "copy")
    path.write_text(text)
    with pytest.raises(DataError, match=message):
        read_kitti360(tmp_path / "copy", layout.sequence_name(2))


def test_without_a_timestamps_file_the_reader_falls_back_to_10_hz(synthetic, tmp_path) -> None:
    path = _kitti360_copy(synthetic, tmp_path / "copy")
    path.unlink()
    sequence = read_kitti360(tmp_path / "copy", layout.sequence_name(2))
    assert all(frame.timestamp is None for frame in sequence.frames)
    assert sequence.timestamp(2) == pytest.approx(0.2)


def _folder(tmp_path: Path) -> Path:
    """The hand-written KITTI-360 fixture re-laid in the plain folder layout."""
    root = fixture.write_sequence(tmp_path / "kitti")
    target = tmp_path / "mine"
    (target / "images").mkdir(parents=True)
    (target / "instances").mkdir()
    np.savetxt(target / "intrinsics.txt", fixture.INTRINSICS)
    shutil.copy(layout.poses_path(root, fixture.SEQUENCE), target / "poses.txt")
    masks = layout.instance_dir(root, fixture.SEQUENCE)
    for frame in fixture.FRAMES:
        raw = np.asarray(Image.open(masks / layout.frame_file_name(frame))).astype(np.uint16)
        Image.fromarray(np.where(raw == 26005, 3, 0).astype(np.uint16)).save(target / "instances" / f"{frame:06d}.png")
    return target


def test_folder_layout_reads_its_optional_timestamps(tmp_path) -> None:
    folder = _folder(tmp_path)
    assert all(frame.timestamp is None for frame in read_folder(folder).frames)
    stamps = {frame: 100.0 + 0.25 * frame for frame in fixture.FRAMES}  # 4 Hz, not the fallback
    (folder / "timestamps.txt").write_text("".join(f"{f} {t}\n" for f, t in reversed(stamps.items())))
    sequence = read_folder(folder)
    assert [sequence.timestamp(f) for f in sequence.frame_indices] == [stamps[f] for f in sequence.frame_indices]


@pytest.mark.parametrize(("text", "message"), [
    ("0 1.0\n1 x\n", r"timestamps.txt:2: malformed"),
    ("0 1.0\n1 1.1 extra\n", r"timestamps.txt:2: malformed"),
    ("0 1.0\n1 nan\n", r"timestamps.txt:2: malformed"),
    ("0 1.0\n0 1.1\n", r"timestamps.txt:2: frame 0 has a second timestamp"),
    ("0 1.0\n1 0.9\n2 1.2\n3 1.3\n4 1.4\n", r"must increase"),
    ("0 1.0\n1 1.1\n", r"no timestamp for frame\(s\) \[2, 3, 4\]"),
])
def test_a_malformed_folder_timestamps_file_is_a_clear_error(tmp_path, text, message) -> None:
    folder = _folder(tmp_path)
    (folder / "timestamps.txt").write_text(text)
    with pytest.raises(DataError, match=message):
        read_folder(folder)
