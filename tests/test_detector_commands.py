"""The train and detect commands: flags map onto the configuration; bad checkpoints fail clearly."""

from pathlib import Path

import pytest
import torch
import tyro

from vsrd.commands.detect import Detect
from vsrd.cli import parse
from vsrd.commands.train import Train
from vsrd.detector.recipes import RECIPES
from vsrd.detector.checkpoint import load_detector

REQUIRED = ["--root", "data", "--sequences", "a", "b", "--labels", "labels"]


def test_train_flags_override_the_configuration():
    command = parse(["train", *REQUIRED, "--no-confidence-weighting", "--fraction", "0.25",
                     "--steps", "7", "--detector.input.image-scale", "0.5",
                     "--detector.model.backbone", "resnet", "--init", "pre.pt", "--no-progress"])
    assert isinstance(command, Train)
    assert command.sequences == ("a", "b") and command.init == Path("pre.pt")
    assert command.train.confidence_weighting is False and command.train.fraction == 0.25
    assert command.train.steps == 7 and command.train.progress is False
    assert command.detector.input.image_scale == 0.5
    assert command.detector.model.backbone == "resnet"


def test_train_defaults_are_the_gpu_recipe_with_a_pretrained_backbone():
    command = parse(["train", *REQUIRED])
    assert command.recipe == "gpu"
    assert command.train == RECIPES["gpu"].train and command.detector == RECIPES["gpu"].detector
    assert command.train.confidence_weighting is True and command.train.fraction == 1.0
    model = command.detector.model
    assert model.backbone == "efficientnet_lite0" and model.pretrained
    assert model.size_min == (3.0, 1.5, 1.5) and model.size_max == (5.0, 2.0, 2.0)
    assert command.detector.input.image_scale == 1.0


def test_cpu_recipe_sets_the_defaults_and_explicit_flags_still_win():
    command = parse(["train", *REQUIRED, "--recipe", "cpu"])
    assert command.recipe == "cpu" and command.train == RECIPES["cpu"].train
    assert command.detector.input.image_scale == RECIPES["cpu"].detector.input.image_scale != 1.0
    overridden = parse(["train", "--recipe=cpu", *REQUIRED, "--steps", "3",
                        "--detector.input.image-scale", "1.0"])
    assert overridden.train.steps == 3 and overridden.train.batch_size == RECIPES["cpu"].train.batch_size
    assert overridden.detector.input.image_scale == 1.0


def test_train_from_recipe_for_python_callers():
    command = Train.from_recipe("cpu", Path("data"), ("a",), Path("labels"), out=Path("o"))
    assert command.train == RECIPES["cpu"].train and command.out == Path("o")
    with pytest.raises(ValueError, match="unknown recipe"):
        Train.from_recipe("tpu", Path("data"), ("a",), Path("labels"))


def test_detect_parses_its_flags():
    command = tyro.cli(Detect, args=["--ckpt", "x.pt", "--root", "r", "--sequences", "s", "--out", "o",
                                     "--score-threshold", "0.2"])
    assert command.score_threshold == 0.2 and command.device == "auto" and command.progress
    assert parse(["detect", "--ckpt", "x.pt", "--root", "r", "--sequences", "s", "--out", "o",
                  "--no-progress"]).progress is False


def test_missing_and_foreign_checkpoints_fail_with_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_detector(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="foreign.pt.*not a vsrd detector checkpoint"):
        load_detector(tmp_path / "foreign.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt.pt"):
        load_detector(tmp_path / "corrupt.pt")


@pytest.mark.parametrize("content", [b"not a checkpoint", b""])
def test_detect_with_a_corrupt_checkpoint_reports_one_line(tmp_path, capsys, content):
    from vsrd.cli import main
    from vsrd.detector.toy import write_toy_sequence

    write_toy_sequence(tmp_path / "data" / "toy0", tmp_path / "labels", frames=1, seed=0)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(content)
    capsys.readouterr()
    with pytest.raises(SystemExit) as raised:
        main(["detect", "--ckpt", str(corrupt), "--root", str(tmp_path / "data"),
              "--sequences", "toy0", "--out", str(tmp_path / "pred"), "--no-progress"])
    assert raised.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("vsrd")]
    assert len(lines) == 1 and lines[0].startswith("vsrd detect: error: ")
    assert f"{corrupt}: cannot read checkpoint" in lines[0]


def test_detect_with_a_checkpoint_of_another_network_reports_one_line(tmp_path, capsys):
    from vsrd.cli import main
    from vsrd.detector.checkpoint import checkpoint_state, save_checkpoint
    from vsrd.detector.config import DetectorConfig, ModelConfig
    from vsrd.detector.model import MonocularDetector
    from vsrd.detector.toy import write_toy_sequence

    write_toy_sequence(tmp_path / "data" / "toy0", tmp_path / "labels", frames=1, seed=0)
    config = DetectorConfig(model=ModelConfig.tiny())
    state = checkpoint_state(MonocularDetector(config.model), config, 0)
    state["config"]["model"]["neck_channels"] = 32  # the weights no longer fit the configuration
    save_checkpoint(tmp_path / "mismatch.pt", state)
    capsys.readouterr()
    with pytest.raises(SystemExit) as raised:
        main(["detect", "--ckpt", str(tmp_path / "mismatch.pt"), "--root", str(tmp_path / "data"),
              "--sequences", "toy0", "--out", str(tmp_path / "pred"), "--no-progress"])
    assert raised.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "does not match this detector" in err
