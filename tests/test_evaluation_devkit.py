"""vsrd's default AP against the KITTI devkit's common Python port (mmdet3d 1.4.0, numba).

Differential: the port itself is fetched, imported and run on random cases (see
``devkit_port.py``; skipped with the reason when the wheel or numba cannot be had). Offline: the
same cases with the port's numbers pinned below (printed by ``python tests/test_evaluation_devkit.py``
where the port runs), so CI checks them without the network.

Cases are jittered (the port's float32 rotated IoU gives 0 for identical boxes, vsrd gives 1) and
drawn with ``random.Random.random()`` only, whose sequence Python keeps stable across versions.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import pytest

from devkit_port import PortUnavailable, load_port, port_ap
from vsrd.data.kitti_labels import KittiObject
from vsrd.evaluation import evaluate_frames

TOLERANCE = 0.01  # AP points
DIFFICULTIES = ("easy", "moderate", "hard")
OVERLAPS = ("0.7", "0.5", "0.3")
METRICS = ("3d", "bev", "2d")


@dataclass(frozen=True)
class CaseSpec:
    seed: int
    frames: int
    max_cars: int
    heights: tuple[float, ...]
    """2D box heights (pixels) to choose from, each jittered by +-0.2 px unless ``exact``."""
    dontcare: bool = False
    exact_heights: bool = False


CASES = {
    # About 180 GT boxes: >= 40 count in every difficulty.
    "large": CaseSpec(seed=1, frames=32, max_cars=9, heights=(60.0, 90.0, 140.0)),
    # Fewer than 40 counted boxes: the devkit's cap.
    "small": CaseSpec(seed=2, frames=6, max_cars=4, heights=(70.0, 120.0)),
    # 2D heights at and around Easy's 40 px and Moderate/Hard's 25 px limits, for GT (<= limit
    # is too small) and detections (< limit is ignored).
    "height_edges": CaseSpec(seed=3, frames=12, max_cars=6, heights=(24.9, 25.0, 25.1, 39.9, 40.0, 40.1),
                             exact_heights=True),
    # DontCare regions (2D false positives inside them do not count), Vans, other classes.
    "dontcare": CaseSpec(seed=4, frames=12, max_cars=6, heights=(50.0, 100.0), dontcare=True),
}


def make_case(spec: CaseSpec) -> tuple[list[list[KittiObject]], list[list[KittiObject]]]:
    """GT frames of parked cars 4 m apart (some Vans, occluded, truncated; a few pedestrians) and
    predictions: at most one jittered detection per GT, sometimes a duplicate, plus false
    positives and detections of other classes; scores random with some ties."""
    rnd = random.Random(spec.seed)

    def uniform(low, high):
        return low + (high - low) * rnd.random()

    def pick(options):
        return options[min(int(rnd.random() * len(options)), len(options) - 1)]

    def box2d(left, top, height):
        return (left, top, left + 1.6 * height, top + height)

    gt_frames, pred_frames = [], []
    for _ in range(spec.frames):
        gts, dets = [], []
        for slot in range(1 + int(rnd.random() * (spec.max_cars + 1))):
            height = pick(spec.heights) + (0.0 if spec.exact_heights else uniform(-0.2, 0.2))
            left, top = 30.0 + 140.0 * slot + uniform(-5, 5), uniform(80, 200)
            gt = KittiObject(
                type=pick(("Car",) * 8 + ("Van", "Pedestrian")),
                truncation=pick((0.0, 0.0, 0.0, 0.1, 0.2, 0.4, 0.7)),
                occlusion=pick((0, 0, 0, 0, 1, 2, 3)),
                alpha=0.0,
                box2d=box2d(left, top, height),
                dimensions=(uniform(1.4, 1.7), uniform(1.6, 1.9), uniform(3.6, 4.6)),
                location=(-18.0 + 4.0 * slot + uniform(-0.3, 0.3), uniform(1.4, 1.8), uniform(8, 45)),
                rotation_y=uniform(-math.pi, math.pi),
            )
            gts.append(gt)
            for copy in range(2):
                if rnd.random() > (0.8 if copy == 0 else 0.15):
                    continue
                det_height = (pick(spec.heights) if spec.exact_heights and rnd.random() < 0.5
                              else height + uniform(-3, 3))
                dets.append(KittiObject(
                    type=pick(("Car",) * 9 + ("Cyclist",)),
                    truncation=0.0, occlusion=0, alpha=0.0,
                    box2d=box2d(left + uniform(-6, 6), top + uniform(-4, 4), det_height),
                    dimensions=tuple(v * uniform(0.95, 1.05) for v in gt.dimensions),
                    location=(gt.location[0] + uniform(-0.4, 0.4), gt.location[1] + uniform(-0.1, 0.1),
                              gt.location[2] + uniform(-0.8, 0.8)),
                    rotation_y=gt.rotation_y + uniform(-0.15, 0.15),
                    score=pick((0.5, round(rnd.random(), 3), rnd.random(), rnd.random())),
                ))
        for _ in range(int(rnd.random() * 2.5)):  # false positives
            height = pick(spec.heights) + uniform(-1, 1)
            dets.append(KittiObject(
                type="Car", truncation=0.0, occlusion=0, alpha=0.0,
                box2d=box2d(uniform(0, 1300), uniform(80, 200), height),
                dimensions=(1.5, 1.8, 4.2), location=(uniform(-20, 20), 1.6, uniform(8, 45)),
                rotation_y=uniform(-math.pi, math.pi), score=rnd.random(),
            ))
        if spec.dontcare:
            for _ in range(int(rnd.random() * 3)):
                left, top = uniform(0, 1300), uniform(60, 180)
                gts.append(KittiObject(
                    type="DontCare", truncation=-1.0, occlusion=-1, alpha=-10.0,
                    box2d=(left, top, left + uniform(100, 300), top + uniform(80, 160)),
                    dimensions=(-1.0, -1.0, -1.0), location=(-1000.0, -1000.0, -1000.0),
                    rotation_y=-10.0,
                ))
        gt_frames.append(gts)
        pred_frames.append(dets)
    return gt_frames, pred_frames


def vsrd_ap(gt_frames, pred_frames) -> dict:
    return evaluate_frames(gt_frames, pred_frames).ap


def differences(expected: dict, got: dict) -> list[str]:
    """Cells where |AP difference| > TOLERANCE; vsrd's None (no counted GT) stands for the
    port's 0."""
    bad = []
    for recall_set in ("AP40", "AP11"):
        for metric in METRICS:
            for overlap in OVERLAPS:
                for difficulty in DIFFICULTIES:
                    want = expected[recall_set][metric][overlap][difficulty]
                    have = got[recall_set][metric][overlap][difficulty]
                    if abs(want - (0.0 if have is None else have)) > TOLERANCE:
                        bad.append(f"{recall_set} {metric}@{overlap} {difficulty}: devkit port "
                                   f"{want:.3f}, vsrd {have}")
    return bad


@pytest.fixture(scope="module")
def port():
    try:
        return load_port()
    except PortUnavailable as error:
        pytest.skip(f"the devkit port (mmdet3d 1.4.0 eval.py with numba) is unavailable: {error}")


@pytest.mark.parametrize("name", list(CASES))
def test_matches_the_devkit_port(name, port):
    gt_frames, pred_frames = make_case(CASES[name])
    expected = port_ap(port, gt_frames, pred_frames)
    assert differences(expected, vsrd_ap(gt_frames, pred_frames)) == []
    # The pinned numbers are the port's (so the offline test checks the same thing).
    assert differences(expected, unpack(PINNED[name])) == []


@pytest.mark.parametrize("name", list(CASES))
def test_matches_pinned_devkit_port_numbers(name):
    gt_frames, pred_frames = make_case(CASES[name])
    assert differences(unpack(PINNED[name]), vsrd_ap(gt_frames, pred_frames)) == []


def test_cases_cover_what_they_claim():
    counted = {name: evaluate_frames(*make_case(spec)).counted_gt for name, spec in CASES.items()}
    assert min(counted["large"].values()) >= 40
    assert 0 < max(counted["small"].values()) < 40
    gt_frames, pred_frames = make_case(CASES["height_edges"])
    heights = {round(o.box2d[3] - o.box2d[1], 6) for frame in gt_frames + pred_frames for o in frame}
    assert {25.0, 40.0} <= heights
    dontcare = sum(o.type == "DontCare" for frame in make_case(CASES["dontcare"])[0] for o in frame)
    assert dontcare >= 5


def unpack(pinned: dict) -> dict:
    """``{recall_set: {metric: [[easy, moderate, hard] per overlap 0.7, 0.5, 0.3]}}`` -> the
    nested AP dict."""
    return {
        recall_set: {
            metric: {
                overlap: dict(zip(DIFFICULTIES, rows[k])) for k, overlap in enumerate(OVERLAPS)
            }
            for metric, rows in by_metric.items()
        }
        for recall_set, by_metric in pinned.items()
    }


def pack(ap: dict) -> dict:
    return {
        recall_set: {
            metric: [[round(ap[recall_set][metric][o][d], 4) for d in DIFFICULTIES] for o in OVERLAPS]
            for metric in METRICS
        }
        for recall_set in ("AP40", "AP11")
    }


# The port's AP (percent) on CASES, printed by running this file where the port runs.
PINNED: dict = {'large': {'AP40': {'3d': [[0.0, 0.2587, 1.0338],
                                          [5.911, 13.212, 19.4682],
                                          [30.1468, 43.2186, 47.1494]],
                                   'bev': [[0.9211, 2.4899, 3.8492],
                                           [7.687, 15.2081, 22.2377],
                                           [30.1468, 43.2186, 47.1494]],
                                   '2d': [[30.1468, 43.2186, 47.1494],
                                          [30.1468, 43.2186, 47.1494],
                                          [30.1468, 43.2186, 47.2585]]},
                          'AP11': {'3d': [[0.0739, 2.2727, 3.0246],
                                          [6.5999, 14.6586, 19.3494],
                                          [29.0152, 45.8002, 49.5058]],
                                   'bev': [[1.1164, 4.0518, 5.772],
                                           [7.5185, 15.7842, 23.6472],
                                           [29.0152, 45.8002, 49.5058]],
                                   '2d': [[29.0152, 45.8002, 49.5058],
                                          [29.0152, 45.8002, 49.5058],
                                          [29.0152, 45.8002, 49.9027]]}},
                'small': {'AP40': {'3d': [[0.0, 0.0, 1.75], [4.375, 4.375, 9.7273], [7.5, 7.5, 13.1818]],
                                   'bev': [[0.0, 0.0, 1.8269], [7.5, 7.5, 13.1818], [7.5, 7.5, 13.1818]],
                                   '2d': [[7.5, 7.5, 13.1818], [7.5, 7.5, 13.1818], [7.5, 7.5, 13.1818]]},
                          'AP11': {'3d': [[3.0303, 3.0303, 4.5455],
                                          [9.0909, 9.0909, 14.0496],
                                          [9.0909, 9.0909, 18.1818]],
                                   'bev': [[3.0303, 3.0303, 4.5455],
                                           [9.0909, 9.0909, 18.1818],
                                           [9.0909, 9.0909, 18.1818]],
                                   '2d': [[9.0909, 9.0909, 18.1818],
                                          [9.0909, 9.0909, 18.1818],
                                          [9.0909, 9.0909, 18.1818]]}},
                'height_edges': {'AP40': {'3d': [[0.0, 0.4412, 0.4412],
                                                 [0.0, 5.1852, 7.7586],
                                                 [0.0, 13.75, 20.9682]],
                                          'bev': [[0.0, 1.0044, 1.695],
                                                  [0.0, 7.2, 11.7857],
                                                  [0.0, 13.75, 20.9682]],
                                          '2d': [[0.0, 7.5, 10.4203],
                                                 [0.0, 7.5, 11.4706],
                                                 [0.0, 16.5814, 24.2162]]},
                                 'AP11': {'3d': [[1.1364, 0.8021, 0.8021],
                                                 [1.5152, 5.3872, 9.4044],
                                                 [2.2727, 13.6364, 20.3636]],
                                          'bev': [[1.2987, 1.2397, 3.0015],
                                                  [1.8182, 9.8182, 11.6883],
                                                  [2.2727, 13.6364, 20.3636]],
                                          '2d': [[1.2987, 9.0909, 10.3448],
                                                 [1.2987, 9.0909, 13.9037],
                                                 [3.0303, 20.0758, 27.4271]]}},
                'dontcare': {'AP40': {'3d': [[0.0, 2.3351, 2.3351],
                                             [1.0, 10.5063, 17.1514],
                                             [1.4583, 13.6225, 22.412]],
                                      'bev': [[0.0, 3.1499, 3.8467],
                                              [1.0, 10.5259, 17.2179],
                                              [1.4583, 13.6225, 22.412]],
                                      '2d': [[1.4583, 13.6798, 22.6605],
                                             [1.4583, 13.6798, 22.6605],
                                             [1.4583, 13.7114, 22.7955]]},
                             'AP11': {'3d': [[0.8264, 4.5977, 4.5977],
                                             [1.8182, 12.4506, 17.4935],
                                             [3.0303, 15.6938, 25.3775]],
                                      'bev': [[0.8264, 4.9784, 5.0831],
                                              [1.8182, 12.4506, 17.4935],
                                              [3.0303, 15.6938, 25.3775]],
                                      '2d': [[3.0303, 15.6938, 25.6034],
                                             [3.0303, 15.6938, 25.6034],
                                             [3.0303, 15.6938, 25.7261]]}}}


if __name__ == "__main__":
    import pprint

    reference = load_port()
    pprint.pprint({name: pack(port_ap(reference, *make_case(spec))) for name, spec in CASES.items()},
                  width=100, sort_dicts=False)
