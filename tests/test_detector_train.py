"""Detector training and inference end to end on a toy scene (tiny backbone, CPU)."""

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from vsrd.cli import main
from vsrd.data.folder import open_sequence
from vsrd.data.kitti_labels import kitti_object_from_box, read_kitti_labels, write_kitti_labels
from vsrd.detector.checkpoint import load_detector, read_checkpoint
from vsrd.detector.config import AugmentConfig, DetectorConfig, ModelConfig, TargetConfig, TrainConfig
from vsrd.detector.dataset import (
    DetectionDataset,
    find_labelled_frames,
    read_frame_labels,
    select_fraction,
)
from vsrd.detector.model import MonocularDetector
from vsrd.detector.infer import detect_sequence, write_detections
from vsrd.detector.toy import ToySceneConfig, write_toy_sequence
from vsrd.detector.train import learning_rate_factor, train_detector
from vsrd.evaluation import Difficulty, EvaluationConfig, evaluate_directories

TINY = DetectorConfig(model=ModelConfig.tiny())
TINY_FLAGS = ["--detector.model.backbone", "resnet", "--detector.model.stem-channels", "8",
              "--detector.model.stage-channels", "8", "16", "16", "32",
              "--detector.model.blocks-per-stage", "1", "--detector.model.neck-channels", "16",
              "--detector.model.head-channels", "16", "--detector.model.group-norm-groups", "4"]
"""Command-line flags of ModelConfig.tiny()."""
EASY_SCENE = ToySceneConfig(cars_per_frame=(1, 2), depth_range=(7.0, 18.0), lateral_range=(-5.0, 5.0))


def quick(steps: int, **changes) -> TrainConfig:
    return dataclasses.replace(
        TrainConfig(steps=steps, batch_size=2, workers=0, log_every=1, warmup_steps=1, progress=False),
        **changes,
    )


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: the suite runs on two shared cores with pytest-xdist, and torch's
    default of one thread per core oversubscribes them (about 20x slower when loaded)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture()
def toy(tmp_path: Path) -> tuple[Path, Path]:
    """(data root holding sequence folder 'toy0', labels root)."""
    write_toy_sequence(tmp_path / "data" / "toy0", tmp_path / "labels", frames=6, seed=0)
    return tmp_path / "data", tmp_path / "labels"


def test_two_training_steps_run_and_write_a_checkpoint_and_log(toy, tmp_path):
    root, labels = toy
    sequence = open_sequence(root, "toy0")
    torch.manual_seed(TrainConfig().seed)
    before = MonocularDetector(TINY.model).state_dict()
    path = train_detector([sequence], labels, tmp_path / "run", TINY, quick(2))
    state = read_checkpoint(path)
    assert state["step"] == 2
    changed = [name for name, value in state["model"].items() if not torch.equal(value, before[name])]
    assert changed, "training changed no weight"
    rows = list(csv.DictReader((tmp_path / "run" / "log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2]
    assert all(np.isfinite(float(r["loss"])) for r in rows)
    assert (tmp_path / "run" / "config.json").is_file()


def test_training_resumes_from_the_last_checkpoint(toy, tmp_path):
    root, labels = toy
    sequence = open_sequence(root, "toy0")
    train_detector([sequence], labels, tmp_path / "run", TINY, quick(2))
    path = train_detector([sequence], labels, tmp_path / "run", TINY, quick(3))
    assert read_checkpoint(path)["step"] == 3
    steps = [int(r["step"]) for r in csv.DictReader((tmp_path / "run" / "log.csv").open())]
    assert steps == [1, 2, 3]


def test_init_starts_from_given_weights(toy, tmp_path):
    root, labels = toy
    sequence = open_sequence(root, "toy0")
    first = train_detector([sequence], labels, tmp_path / "pre", TINY, quick(1))
    # learning rate 0: the fine-tuned weights must equal the initial ones exactly
    tuned = train_detector([sequence], labels, tmp_path / "fine", TINY, quick(1, learning_rate=0.0), init=first)
    a, b = read_checkpoint(first)["model"], read_checkpoint(tuned)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_frames_without_labels_are_skipped_and_fraction_is_deterministic(toy):
    root, labels = toy
    (labels / "toy0" / "0000000002.txt").unlink()
    sequence = open_sequence(root, "toy0")
    frames = find_labelled_frames([sequence], labels)
    assert [f.frame for f in frames] == [0, 1, 3, 4, 5]
    half = select_fraction(frames, 0.4, seed=0)
    assert len(half) == 2 and half == select_fraction(frames, 0.4, seed=0)
    assert select_fraction(frames, 0.4, seed=1) != half  # another seed, another subset
    with pytest.raises(ValueError):
        select_fraction(frames, 0.0, seed=0)


def test_pseudo_label_confidence_column_is_read_and_ground_truth_has_confidence_one(tmp_path):
    box = dict(centre=np.array([1.0, 0.7, 10.0]), size_lhw=np.array([4.0, 1.6, 1.8]), yaw=0.2,
               box2d=(10.0, 10.0, 50.0, 40.0))
    write_kitti_labels(tmp_path / "pseudo.txt", [kitti_object_from_box(**box, score=0.25),
                                                  kitti_object_from_box(**box, score=1.7)])
    write_kitti_labels(tmp_path / "gt.txt", [kitti_object_from_box(**box)])
    assert np.allclose(read_frame_labels(tmp_path / "pseudo.txt").confidence, [0.25, 1.0])
    gt = read_frame_labels(tmp_path / "gt.txt")
    assert np.allclose(gt.confidence, [1.0])
    assert np.allclose(gt.centre, [[1.0, 0.7, 10.0]], atol=1e-6)
    assert np.allclose(gt.size, [[4.0, 1.6, 1.8]], atol=1e-6)


def test_dataset_items_have_consistent_shapes(toy):
    root, labels = toy
    sequence = open_sequence(root, "toy0")
    dataset = DetectionDataset([sequence], find_labelled_frames([sequence], labels), TINY.input,
                               TINY.model, TINY.targets, AugmentConfig())
    item = dataset[0]
    assert item["image"].shape == (3, 64, 160)
    assert item["heatmap"].shape == (1, 16, 40)
    assert bool(item["mask"].any())
    draws = set()
    for epoch in range(4):
        dataset.set_epoch(epoch)
        draws.add(dataset.transform(0))
    assert len(draws) == 4  # a new augmentation draw every epoch
    dataset.set_epoch(0)
    assert dataset.transform(0) in draws  # and the same draw for the same epoch


def test_unlabelled_masks_become_ignore_regions_only_with_the_option(toy):
    root, labels = toy
    sequence = open_sequence(root, "toy0")
    frames = find_labelled_frames([sequence], labels)
    path = frames[0].label_path
    objects = read_kitti_labels(path)
    on = dataclasses.replace(TINY.targets, ignore_unlabelled_masks=True)

    def ignore(config):
        return DetectionDataset([sequence], frames, TINY.input, TINY.model, config, None)[0]["ignore"][0]

    assert torch.equal(ignore(on), ignore(TINY.targets))  # every mask has its label: nothing changes
    largest = max(range(len(objects)), key=lambda k: objects[k].box2d[3] - objects[k].box2d[1])
    write_kitti_labels(path, [obj for k, obj in enumerate(objects) if k != largest])  # its label is lost
    dataset = DetectionDataset([sequence], frames, TINY.input, TINY.model, on, None)
    x1, y1, x2, y2 = dataset.transform(0).boxes2d(np.array([objects[largest].box2d]))[0]
    cell = int((y1 + y2) / 2 // 4), int((x1 + x2) / 2 // 4)  # its centre's stride-4 cell
    assert float(ignore(TINY.targets)[cell]) == 0.0  # a negative without the option
    assert float(ignore(on)[cell]) == 1.0  # ignored with it


def test_learning_rate_warms_up_then_decays_to_the_final_fraction():
    config = TrainConfig(steps=100, warmup_steps=10, final_lr_fraction=0.01)
    assert learning_rate_factor(0, config) == pytest.approx(0.1)
    assert learning_rate_factor(9, config) == pytest.approx(1.0)
    assert learning_rate_factor(10, config) == pytest.approx(1.0)
    assert learning_rate_factor(55, config) == pytest.approx(0.505)
    assert learning_rate_factor(100, config) == pytest.approx(0.01)


def test_detect_writes_valid_kitti_files_through_the_cli(toy, tmp_path):
    root, labels = toy
    main(["train", "--root", str(root), "--sequences", "toy0", "--labels", str(labels),
          "--out", str(tmp_path / "run"), "--steps", "2", "--batch-size", "2", *TINY_FLAGS,
          "--workers", "0", "--no-progress"])
    main(["detect", "--ckpt", str(tmp_path / "run" / "last.pt"), "--root", str(root),
          "--sequences", "toy0", "--out", str(tmp_path / "pred"), "--score-threshold", "0.0",
          "--device", "cpu"])
    files = sorted((tmp_path / "pred" / "toy0").glob("*.txt"))
    assert [f.name for f in files] == [f"{i:010d}.txt" for i in range(6)]
    for path in files:
        lines = path.read_text().splitlines()
        assert lines and all(len(line.split()) == 16 for line in lines)
        objects = read_kitti_labels(path)
        scores = [obj.score for obj in objects]
        assert scores == sorted(scores, reverse=True)
        for obj in objects:
            x1, y1, x2, y2 = obj.box2d
            assert 0 <= x1 <= x2 <= 159 and 0 <= y1 <= y2 <= 63
            h, w, l = obj.dimensions
            assert 1.5 <= h <= 2.0 and 1.5 <= w <= 2.0 and 3.0 <= l <= 5.0
    evaluate_directories(labels, tmp_path / "pred")  # the evaluator accepts the files


@pytest.mark.slow
def test_overfitting_a_tiny_toy_set_lifts_ap(tmp_path):
    write_toy_sequence(tmp_path / "data" / "toy0", tmp_path / "labels", frames=6, seed=0, config=EASY_SCENE)
    sequence = open_sequence(tmp_path / "data", "toy0")
    config = dataclasses.replace(TINY, augment=AugmentConfig(scale_jitter=0, shift_jitter=0, flip_probability=0))
    train = TrainConfig(steps=250, batch_size=4, workers=0, log_every=50, warmup_steps=20,
                        learning_rate=3e-3, progress=False)
    # 10 boxes: the uncapped thresholds (the devkit's default would cap AP40 at 22.5 % here).
    every_box = EvaluationConfig(metrics=("bev",), overlaps=(0.5,), recall_sets=("AP40",),
                                 difficulties=(Difficulty("all", TargetConfig().min_box_height, 3, 1.0),),
                                 recall_thresholds="uncapped")

    def bev_ap(run: Path) -> float:
        model, loaded = load_detector(run)
        write_detections(tmp_path / run.parent.name, "toy0", detect_sequence(model, loaded, sequence))
        return evaluate_directories(tmp_path / "labels", tmp_path / run.parent.name,
                                    config=every_box)["Car"]["AP40"]["bev"]["0.5"]["all"]

    untrained = train_detector([sequence], tmp_path / "labels", tmp_path / "r0" / "run", config,
                               dataclasses.replace(train, steps=1, learning_rate=0.0))
    trained = train_detector([sequence], tmp_path / "labels", tmp_path / "r1" / "run", config, train)
    assert bev_ap(untrained) < 10.0
    # measured 78.9 on the 2-core sandbox; 50 leaves room for run-to-run noise
    assert bev_ap(trained) > 50.0


@pytest.mark.slow
def test_ddp_under_torchrun_on_cpu_trains_and_checkpoints(toy, tmp_path):
    import os
    import subprocess
    import sys

    root, labels = toy
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    completed = subprocess.run(
        # This interpreter's torchrun: another environment's `torchrun` may come first on PATH.
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         "-m", "vsrd", "train", "--root", str(root),
         "--sequences", "toy0", "--labels", str(labels), "--out", str(tmp_path / "run"), "--steps", "2",
         "--batch-size", "2", *TINY_FLAGS, "--workers", "0", "--no-progress", "--log-every", "1"],
        capture_output=True, text=True, env=environment, timeout=300,
    )
    assert completed.returncode == 0, completed.stderr[-2000:]
    assert read_checkpoint(tmp_path / "run" / "last.pt")["step"] == 2
    rows = list(csv.DictReader((tmp_path / "run" / "log.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2]  # rank 0 alone writes the log


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_two_mixed_precision_steps_on_the_gpu(toy, tmp_path):
    root, labels = toy
    path = train_detector([open_sequence(root, "toy0")], labels, tmp_path / "run", TINY, quick(2))
    state = read_checkpoint(path)
    assert state["step"] == 2
    assert all(torch.isfinite(value).all() for value in state["model"].values() if value.is_floating_point())
