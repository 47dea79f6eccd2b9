"""Frame timestamps of both layouts: read into :attr:`vsrd.data.sequence.Frame.timestamp` (seconds).

- KITTI-360: ``data_2d_raw/<seq>/image_00/timestamps.txt``, one line per frame (line number =
  frame index, from 0), ``YYYY-MM-DD HH:MM:SS.fffffffff`` (nanoseconds), read as seconds since
  the Unix epoch (UTC assumed; only differences matter).
- Plain folder: optional ``timestamps.txt``, per line a frame index and seconds.

A missing file means no timestamps (:meth:`vsrd.data.sequence.Sequence.timestamp` falls back to
10 Hz). A present file must be well formed, cover every frame used and increase with the frame
index: otherwise a :class:`vsrd.data.sequence.DataError` names the file and line.
"""

from __future__ import annotations

import dataclasses
import re
from datetime import datetime, timezone
from pathlib import Path

from vsrd.data.sequence import DataError, Frame

_KITTI360_LINE = re.compile(r"^(\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?$")


def format_kitti360_timestamp(nanoseconds: int) -> str:
    """KITTI-360's timestamp text of a time in nanoseconds since the Unix epoch (UTC).

    >>> format_kitti360_timestamp(1369730762_904266856)
    '2013-05-28 08:46:02.904266856'
    """
    seconds, fraction = divmod(nanoseconds, 1_000_000_000)
    stamp = datetime.fromtimestamp(seconds, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    return f"{stamp}.{fraction:09d}"


def parse_kitti360_timestamp(text: str) -> float:
    """Seconds since the Unix epoch (UTC) of a KITTI-360 timestamp; ValueError if malformed.

    >>> later = parse_kitti360_timestamp("2013-05-28 08:46:02.904266856")
    >>> round(later - parse_kitti360_timestamp("2013-05-28 08:46:02.804266856"), 6)
    0.1
    """
    match = _KITTI360_LINE.match(text.strip())
    if match is None:
        raise ValueError(f"expected YYYY-MM-DD HH:MM:SS.fffffffff, found {text.strip()!r}")
    whole = datetime.strptime(match.group(1), "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
    fraction = match.group(2) or "0"
    return whole.timestamp() + int(fraction) / 10 ** len(fraction)


def read_kitti360_timestamps(path: Path) -> dict[int, float] | None:
    """Frame index (line number from 0) -> seconds, or None when the file does not exist."""
    if not path.is_file():
        return None
    lines = path.read_text().splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    stamps = {}
    for index, line in enumerate(lines):
        try:
            stamps[index] = parse_kitti360_timestamp(line)
        except ValueError as error:
            raise DataError(f"{path}:{index + 1}: malformed timestamp ({error})") from None
    return _increasing(stamps, path)


def read_folder_timestamps(path: Path) -> dict[int, float] | None:
    """Frame index -> seconds from lines ``<frame> <seconds>``, or None when the file does not exist."""
    if not path.is_file():
        return None
    stamps: dict[int, float] = {}
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            if len(fields) != 2:
                raise ValueError(f"expected a frame index and seconds, found {len(fields)} values")
            frame, seconds = int(fields[0]), float(fields[1])
            if seconds != seconds or abs(seconds) == float("inf"):
                raise ValueError("NaN or infinite time")
        except ValueError as error:
            raise DataError(f"{path}:{number}: malformed timestamp line ({error})") from None
        if frame in stamps:
            raise DataError(f"{path}:{number}: frame {frame} has a second timestamp")
        stamps[frame] = seconds
    return _increasing(stamps, path)


def _increasing(stamps: dict[int, float], path: Path) -> dict[int, float]:
    previous = None
    for frame in sorted(stamps):
        if previous is not None and stamps[frame] <= stamps[previous]:
            raise DataError(f"{path}: timestamps must increase with the frame index "
                            f"(frame {frame}: {stamps[frame]:.9f} s, frame {previous}: {stamps[previous]:.9f} s)")
        previous = frame
    return stamps


def with_timestamps(frames: list[Frame], stamps: dict[int, float] | None, path: Path | None = None) -> list[Frame]:
    """The frames with their recorded timestamps (unchanged when ``stamps`` is None). Raises
    DataError when a frame has none (mixing recorded and fallback clocks would be wrong)."""
    if stamps is None:
        return frames
    missing = [frame.index for frame in frames if frame.index not in stamps]
    if missing:
        where = f"{path}: " if path is not None else ""
        raise DataError(f"{where}no timestamp for frame(s) {missing[:5]}{' ...' if len(missing) > 5 else ''} "
                        f"(the file has {len(stamps)} entries)")
    return [dataclasses.replace(frame, timestamp=stamps[frame.index]) for frame in frames]
