"""COCO-style instance masks for the plain folder layout: ``instances.json`` instead of PNGs.

Segmenters and trackers usually write COCO instance annotations; the folder reader accepts them
as they are (``my_scene/instances.json`` in place of ``my_scene/instances/``)::

    {
      "images": [{"id": 7, "file_name": "000012.png", "frame": 12, "width": 1408, "height": 376}],
      "categories": [{"id": 3, "name": "car"}],
      "annotations": [{"id": 1, "image_id": 7, "category_id": 3, "track_id": 5,
                       "segmentation": [[x1, y1, x2, y2, ...]]}]
    }

- ``images``: ``id``, ``file_name`` and the frame index (``frame`` or ``frame_index``; without
  either, the digits of the file name's stem); ``width`` and ``height`` where given must agree
  with each other.
- ``annotations``: ``segmentation`` as polygons (a list of ``[x, y, ...]`` lists, COCO pixel
  coordinates: pixel (0, 0) covers [0, 1] x [0, 1]), uncompressed RLE (``counts`` a list) or
  compressed RLE (``counts`` a string), with ``size = [height, width]``; the track id in
  ``track_id`` (or ``instance_id``), a positive integer that stays the same for the same car
  over time (0 means "no instance" in vsrd's maps); ``category_id``.
- ``categories``: optional. The name ``car`` (any case) becomes vsrd's ``Car``; other names are
  kept. Without ``categories`` every annotation is a car (as without ``classes.json``).

Overlaps are resolved by painting the annotations in the order they appear in the file: where
two masks overlap, the later one wins (sort your annotations far to near for occlusion order).
Decoding uses ``pycocotools`` (``pip install "vsrd[coco]"``), lazily, one frame at a time; the
whole file is checked when the sequence is opened, and errors name the file and the image or
annotation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vsrd.conventions import CAR
from vsrd.data.sequence import DataError

COCO_FILE = "instances.json"
"""The file name the folder reader looks for."""

TRACK_ID_FIELDS = ("track_id", "instance_id")
FRAME_FIELDS = ("frame", "frame_index")
POLYGON_TOLERANCE_PX = 1.0
"""Polygon vertices may stray this far outside the image (contour tracers round outwards)."""


@dataclass(frozen=True)
class CocoAnnotation:
    """One checked annotation: its id, track id, class name and raw segmentation."""

    id: int
    track_id: int
    class_name: str
    segmentation: object


class CocoInstances:
    """Instance decoder of a COCO file: rasterises one frame's annotations into an id map.

    It plays the role of :data:`vsrd.data.sequence.InstanceDecoder` for the folder layout;
    :meth:`decode_frame` replaces reading a PNG, so nothing downstream knows the layout.
    A frame's ``instance_path`` is ``<folder>/instances.json/<frame:010d>`` (not a file: the
    frame's place in the JSON, which error messages name).
    """

    def __init__(self, path: Path, image_size: tuple[int, int],
                 annotations: dict[int, list[CocoAnnotation]], image_names: dict[int, str]):
        self.path = path
        self.image_size = image_size
        self.annotations = annotations
        self.image_names = image_names
        self.track_classes = {a.track_id: a.class_name for frame in annotations.values() for a in frame}

    @property
    def frames(self) -> list[int]:
        return sorted(self.annotations)

    def instance_path(self, frame: int) -> Path:
        return self.path / f"{frame:010d}"

    def decode_frame(self, path: Path, image_size: tuple[int, int]) -> tuple[np.ndarray, dict[int, str]]:
        """(H, W) int64 track ids (0 = none, later annotations painted over earlier ones) and the
        class of each id present, for the frame that ``path`` names."""
        frame = int(path.name)
        if tuple(image_size) != tuple(self.image_size):
            raise DataError(f"{self.path}: images are {self.image_size[0]}x{self.image_size[1]} "
                            f"but the sequence says {image_size[0]}x{image_size[1]}")
        width, height = self.image_size
        ids = np.zeros((height, width), dtype=np.int64)
        classes: dict[int, str] = {}
        for annotation in self.annotations.get(frame, []):
            mask = decode_segmentation(annotation.segmentation, height, width)
            if mask.any():
                ids[mask] = annotation.track_id
        for value in np.unique(ids):
            if value != 0:
                classes[int(value)] = self.track_classes[int(value)]
        return ids, classes

    def __call__(self, raw: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
        """An already rasterised id map of this file's tracks (the ``InstanceDecoder`` form)."""
        ids = raw.astype(np.int64)
        return ids, {int(v): self.track_classes.get(int(v), "unknown") for v in np.unique(ids) if v != 0}


def decode_segmentation(segmentation: object, height: int, width: int) -> np.ndarray:
    """(H, W) bool mask of a COCO segmentation (polygons, uncompressed or compressed RLE)."""
    try:
        from pycocotools import mask as coco_mask
    except ImportError:
        raise DataError(
            f"{COCO_FILE} needs pycocotools to decode masks: pip install \"vsrd[coco]\""
        ) from None
    if isinstance(segmentation, list):
        rles = coco_mask.frPyObjects([list(map(float, p)) for p in segmentation], height, width)
        rle = coco_mask.merge(rles)
    elif isinstance(segmentation["counts"], list):
        rle = coco_mask.frPyObjects(segmentation, height, width)
    else:
        counts = segmentation["counts"]
        rle = {"size": list(segmentation["size"]),
               "counts": counts.encode("ascii") if isinstance(counts, str) else counts}
    return coco_mask.decode(rle).astype(bool)


def read_coco_instances(path: Path, image_size: tuple[int, int] | None = None) -> CocoInstances:
    """Read and check ``instances.json``; no mask is decoded yet.

    ``image_size`` (width, height), where known, must match the images' ``width``/``height``;
    without it, those fields set the size (then they are required).
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DataError(f"{path}: cannot read COCO instances ({error})") from None
    if not isinstance(document, dict) or not isinstance(document.get("images"), list) \
            or not isinstance(document.get("annotations"), list):
        raise DataError(f"{path}: expected a JSON object with 'images' and 'annotations' lists")
    frames, names, size = _read_images(path, document["images"], image_size)
    categories = _read_categories(path, document.get("categories"))
    by_frame: dict[int, list[CocoAnnotation]] = {frame: [] for frame in frames.values()}
    seen: dict[tuple[int, int], int] = {}
    for position, raw in enumerate(document["annotations"]):
        annotation, image_id = _read_annotation(path, position, raw, frames, categories, size)
        frame = frames[image_id]
        key = (frame, annotation.track_id)
        if key in seen:
            raise DataError(
                f"{path}: image {names[frame]!r} (frame {frame}): track id {annotation.track_id} "
                f"is used by annotations {seen[key]} and {annotation.id}; one id per object"
            )
        seen[key] = annotation.id
        by_frame[frame].append(annotation)
    return CocoInstances(path, size, by_frame, names)


def _read_images(path: Path, images: list, image_size: tuple[int, int] | None
                 ) -> tuple[dict[object, int], dict[int, str], tuple[int, int]]:
    frames: dict[object, int] = {}
    names: dict[int, str] = {}
    sizes = set()
    for position, image in enumerate(images):
        if not isinstance(image, dict) or "id" not in image or "file_name" not in image:
            raise DataError(f"{path}: images[{position}] needs 'id' and 'file_name'")
        name = str(image["file_name"])
        frame = next((image[key] for key in FRAME_FIELDS if key in image), None)
        if frame is None:
            stem = Path(name).stem
            if not stem.isdigit():
                raise DataError(f"{path}: image {name!r} has no 'frame' and its name is not a number")
            frame = int(stem)
        if not isinstance(frame, int) or isinstance(frame, bool) or frame < 0:
            raise DataError(f"{path}: image {name!r}: frame must be an integer >= 0, got {frame!r}")
        if frame in names:
            raise DataError(f"{path}: images {names[frame]!r} and {name!r} are both frame {frame}")
        if image["id"] in frames:
            raise DataError(f"{path}: image id {image['id']!r} appears twice")
        frames[image["id"]] = frame
        names[frame] = name
        if "width" in image and "height" in image:
            sizes.add((int(image["width"]), int(image["height"])))
    if len(sizes) > 1:
        raise DataError(f"{path}: images of different sizes {sorted(sizes)}; one camera expected")
    if image_size is not None:
        if sizes and sizes != {tuple(image_size)}:
            (found,) = sizes
            raise DataError(f"{path}: images are {found[0]}x{found[1]} but the image files are "
                            f"{image_size[0]}x{image_size[1]}")
        return frames, names, tuple(image_size)
    if not sizes:
        raise DataError(f"{path}: images need 'width' and 'height'")
    return frames, names, sizes.pop()


def _read_categories(path: Path, categories: object) -> dict[object, str] | None:
    if categories is None:
        return None
    if not isinstance(categories, list) or not all(isinstance(c, dict) and "id" in c and "name" in c
                                                   for c in categories):
        raise DataError(f"{path}: 'categories' must be a list of {{'id', 'name'}} objects")
    return {c["id"]: CAR if str(c["name"]).lower() == CAR.lower() else str(c["name"]) for c in categories}


def _read_annotation(path: Path, position: int, raw: object, frames: dict[object, int],
                     categories: dict[object, str] | None, size: tuple[int, int]
                     ) -> tuple[CocoAnnotation, object]:
    if not isinstance(raw, dict):
        raise DataError(f"{path}: annotations[{position}] is not an object")
    annotation_id = raw.get("id", position)
    where = f"{path}: annotation {annotation_id}"
    image_id = raw.get("image_id")
    if image_id not in frames:
        raise DataError(f"{where}: unknown image_id {image_id!r} (not in 'images')")
    track = next((raw[key] for key in TRACK_ID_FIELDS if key in raw), None)
    if not isinstance(track, int) or isinstance(track, bool) or track <= 0:
        raise DataError(f"{where}: needs a positive integer 'track_id' (or 'instance_id'), got {track!r}")
    if categories is None:
        class_name = CAR
    elif raw.get("category_id") in categories:
        class_name = categories[raw["category_id"]]
    else:
        raise DataError(f"{where}: unknown category_id {raw.get('category_id')!r}")
    segmentation = raw.get("segmentation")
    _check_segmentation(where, segmentation, size)
    return CocoAnnotation(int(annotation_id), track, class_name, segmentation), image_id


def _check_segmentation(where: str, segmentation: object, size: tuple[int, int]) -> None:
    width, height = size
    if isinstance(segmentation, list):
        if not segmentation:
            raise DataError(f"{where}: empty polygon list")
        for polygon in segmentation:
            points = np.asarray(polygon, dtype=np.float64) if isinstance(polygon, list) else None
            if points is None or points.ndim != 1 or points.size < 6 or points.size % 2:
                raise DataError(f"{where}: a polygon must be a flat list [x1, y1, x2, y2, ...] "
                                "of at least 3 points")
            xs, ys = points[0::2], points[1::2]
            tol = POLYGON_TOLERANCE_PX
            if xs.min() < -tol or ys.min() < -tol or xs.max() > width + tol or ys.max() > height + tol:
                raise DataError(
                    f"{where}: polygon reaches ({xs.min():.1f}..{xs.max():.1f}, "
                    f"{ys.min():.1f}..{ys.max():.1f}), outside the {width}x{height} image"
                )
        return
    if isinstance(segmentation, dict) and "counts" in segmentation and "size" in segmentation:
        if list(segmentation["size"]) != [height, width]:
            raise DataError(f"{where}: RLE size {list(segmentation['size'])} (height, width) is "
                            f"outside the {width}x{height} image; expected [{height}, {width}]")
        counts = segmentation["counts"]
        if isinstance(counts, list) and sum(int(c) for c in counts) != width * height:
            raise DataError(f"{where}: uncompressed RLE covers {sum(counts)} pixels, "
                            f"not {width}x{height}")
        return
    raise DataError(f"{where}: 'segmentation' must be polygons or RLE {{'size', 'counts'}}")
