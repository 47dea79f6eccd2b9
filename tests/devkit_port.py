"""The reference for the evaluator: mmdet3d 1.4.0's numba port of the KITTI devkit, run as is.

``load_port()`` fetches the ``mmdet3d==1.4.0`` wheel from the package index (``pip download
--no-deps``), takes only ``evaluation/functional/kitti_utils/eval.py`` and ``rotate_iou.py`` out of
it (eval.py imports rotate_iou relatively and nothing else besides numba and numpy, so the two
files form a package of their own) and imports them with numba's CUDA simulator
(``NUMBA_ENABLE_CUDASIM=1``: the rotated-IoU kernel runs on the CPU). The files are cached under
``~/.cache/vsrd-tests`` (or ``$VSRD_TEST_CACHE``), so later runs need no network.

``port_ap()`` turns vsrd's :class:`KittiObject` frames into the port's annotation dicts and
returns its AP in vsrd's JSON layout: ``ap[recall_set][metric][overlap][difficulty]``.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from vsrd.data.kitti_labels import KittiObject

WHEEL = "mmdet3d==1.4.0"
PORT_FILES = ("eval.py", "rotate_iou.py")
WHEEL_FOLDER = "mmdet3d/evaluation/functional/kitti_utils/"
PACKAGE = "kitti_devkit_port_mmdet3d_1_4_0"
DIFFICULTIES = ("easy", "moderate", "hard")
METRICS = {"2d": 0, "bev": 1, "3d": 2}


class PortUnavailable(RuntimeError):
    """The port cannot be had here (no numba, no wheel); the message says why."""


def cache_dir() -> Path:
    return Path(os.environ.get("VSRD_TEST_CACHE", Path.home() / ".cache" / "vsrd-tests"))


def _fetch_port_files(target: Path) -> None:
    """Download the wheel and extract the two files into ``target`` (atomically)."""
    with tempfile.TemporaryDirectory() as scratch:
        download = subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", WHEEL, "-d", scratch],
            capture_output=True,
            text=True,
            timeout=300,
        )
        wheels = list(Path(scratch).glob("mmdet3d-*.whl"))
        if download.returncode != 0 or not wheels:
            reason = (download.stderr.strip().splitlines() or ["no wheel"])[-1]
            raise PortUnavailable(f"cannot download {WHEEL}: {reason}")
        staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=".port-"))
        with zipfile.ZipFile(wheels[0]) as wheel:
            for name in PORT_FILES:
                (staging / name).write_bytes(wheel.read(WHEEL_FOLDER + name))
        (staging / "__init__.py").write_text("")
        try:
            staging.rename(target)
        except OSError:  # another worker was faster
            shutil.rmtree(staging, ignore_errors=True)


def load_port():
    """The imported port module (``eval.py``); raises :class:`PortUnavailable`."""
    if "numba" not in sys.modules:
        os.environ["NUMBA_ENABLE_CUDASIM"] = "1"
    try:
        import numba
    except ImportError as error:
        raise PortUnavailable(f"numba is not installed ({error}); pip install numba") from None
    numba.config.ENABLE_CUDASIM = True  # read when numba.cuda is first imported
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    target = root / PACKAGE
    if not all((target / name).is_file() for name in PORT_FILES):
        _fetch_port_files(target)
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        module = importlib.import_module(f"{PACKAGE}.eval")
        importlib.import_module(f"{PACKAGE}.rotate_iou")
    except Exception as error:  # e.g. numba.cuda imported earlier without the simulator
        raise PortUnavailable(f"cannot import the port with numba's CUDA simulator: {error}") from None
    for name in ("eval", "rotate_iou"):  # keep numba's compiled code beside the files
        for function in vars(importlib.import_module(f"{PACKAGE}.{name}")).values():
            if isinstance(function, numba.core.registry.CPUDispatcher):
                function.enable_caching()
    return module


def annotations(frame: list[KittiObject], with_score: bool) -> dict[str, np.ndarray]:
    """One frame in the port's annotation layout (``kitti_common.get_label_anno``: dimensions
    reordered from KITTI's h, w, l to l, h, w)."""
    def column(values, width=None):
        array = np.array(values, dtype=np.float64)
        return array.reshape(-1, width) if width else array.reshape(-1)

    anno = {
        "name": np.array([o.type for o in frame], dtype=object),
        "truncated": column([o.truncation for o in frame]),
        "occluded": column([o.occlusion for o in frame]).astype(np.int64),
        "alpha": column([o.alpha for o in frame]),
        "bbox": column([o.box2d for o in frame], 4),
        "dimensions": column([o.dimensions for o in frame], 3)[:, [2, 0, 1]],
        "location": column([o.location for o in frame], 3),
        "rotation_y": column([o.rotation_y for o in frame]),
    }
    if with_score:
        anno["score"] = column([o.score for o in frame])
    return anno


def port_ap(
    port,
    gt_frames: list[list[KittiObject]],
    pred_frames: list[list[KittiObject]],
    overlaps: tuple[float, ...] = (0.7, 0.5, 0.3),
    metrics: tuple[str, ...] = ("3d", "bev", "2d"),
) -> dict:
    """The port's AP (percent), Car, as ``ap[recall_set][metric][overlap][difficulty]``."""
    gt = [annotations(frame, with_score=False) for frame in gt_frames]
    dt = [annotations(frame, with_score=True) for frame in pred_frames]
    min_overlaps = np.array(overlaps, dtype=np.float64)[:, None, None].repeat(3, axis=1)
    ap: dict = {"AP40": {}, "AP11": {}}
    for metric in metrics:
        result = port.eval_class(gt, dt, [0], [0, 1, 2], METRICS[metric], min_overlaps)
        for recall_set, reduce in (("AP40", port.get_mAP40), ("AP11", port.get_mAP11)):
            values = reduce(result["precision"])[0]  # (difficulty, overlap)
            ap[recall_set][metric] = {
                f"{overlap:g}": {
                    name: float(values[d, k]) for d, name in enumerate(DIFFICULTIES)
                }
                for k, overlap in enumerate(overlaps)
            }
    return ap
