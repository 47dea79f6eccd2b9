"""The train and detect commands: flags map onto the configuration; bad checkpoints fail clearly."""

from pathlib import Path

import pytest
import torch
import tyro

from vsrd.commands.detect import Detect
from vsrd.commands.train import Train
from vsrd.detector.checkpoint import load_detector
from vsrd.detector.config import ModelConfig

REQUIRED = ["--root", "data", "--sequences", "a", "b", "--labels", "labels"]


def test_train_flags_override_the_configuration():
    command = tyro.cli(Train, args=[*REQUIRED, "--no-confidence-weighting", "--fraction", "0.25",
                                    "--steps", "7", "--image-scale", "0.5", "--backbone", "tiny",
                                    "--init", "pre.pt"])
    detector, train = command.resolved()
    assert command.sequences == ("a", "b") and command.init == Path("pre.pt")
    assert train.confidence_weighting is False and train.fraction == 0.25 and train.steps == 7
    assert detector.input.image_scale == 0.5
    assert detector.model == ModelConfig.tiny()


def test_train_defaults_weight_by_confidence_and_use_every_frame():
    detector, train = tyro.cli(Train, args=REQUIRED).resolved()
    assert train.confidence_weighting is True and train.fraction == 1.0
    assert detector.model == ModelConfig()
    assert detector.model.size_min == (3.0, 1.5, 1.5) and detector.model.size_max == (5.0, 2.0, 2.0)


def test_custom_backbone_takes_the_model_flags():
    detector, _ = tyro.cli(Train, args=[*REQUIRED, "--backbone", "custom",
                                        "--detector.model.neck-channels", "24"]).resolved()
    assert detector.model.neck_channels == 24


def test_detect_parses_its_flags():
    command = tyro.cli(Detect, args=["--ckpt", "x.pt", "--root", "r", "--sequences", "s", "--out", "o",
                                     "--score-threshold", "0.2"])
    assert command.score_threshold == 0.2 and command.device == "auto"


def test_missing_and_foreign_checkpoints_fail_with_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_detector(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="foreign.pt.*not a vsrd detector checkpoint"):
        load_detector(tmp_path / "foreign.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt.pt"):
        load_detector(tmp_path / "corrupt.pt")
