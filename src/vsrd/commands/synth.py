"""``vsrd synth``: write a synthetic KITTI-360-layout sequence that the KITTI-360 reader reads."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import tyro

from vsrd.data.synthetic import SynthConfig, generate_sequence
from vsrd.data.synthetic_config import mask_noise_preset, scene_preset


def overlay(preset: object, given: object, plain: object) -> object:
    """``given`` where it differs from ``plain`` (the user set it), else ``preset``; field by
    field, nested dataclasses included. All three are instances of one dataclass."""
    changes = {}
    for item in dataclasses.fields(given):
        value, default = getattr(given, item.name), getattr(plain, item.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            changes[item.name] = overlay(getattr(preset, item.name), value, default)
        elif value == default:
            changes[item.name] = getattr(preset, item.name)
    return dataclasses.replace(given, **changes)


@dataclass(frozen=True)
class Synth:
    """Generate a street drive (parked and moving cars, poles, trees, walls) as a KITTI-360 sequence:
    calibration, poses (cam0_to_world.txt, noisy if asked; cam0_to_world_true.txt, clean), timestamps
    (10 Hz), RGB images, 16-bit instance maps and the 3D box XML (ground truth for evaluation only)."""

    root: Path
    """Dataset root to write (KITTI-360 layout); existing files of the same sequence are replaced."""
    preset: Literal["none", "moving", "demo"] = "none"
    """Scene preset: none (the options below), moving (varied traffic: 7 moving cars, 14 parked) or demo (the embedded scene of vsrd demo). Options you give override the preset where they differ from their listed default."""
    mask_noise: Literal["none", "segmenter"] = "none"
    """Mask-noise preset: none (the --mask-* options below) or segmenter (segmenter-like masks: 28x28 mask head, 1.5 px boundary jitter, small masks missed, rare id switches and splits, 0.3 false positives per frame, touching cars merged; see vsrd.data.synthetic_config.SEGMENTER_MASK_NOISE). Options you give override it where they differ from their listed default."""
    config: Annotated[SynthConfig, tyro.conf.arg(name="")] = SynthConfig()
    """What to generate."""

    def resolved(self) -> SynthConfig:
        """The :class:`vsrd.data.synthetic.SynthConfig` the presets and options describe."""
        plain = SynthConfig()
        base = mask_noise_preset(scene_preset(plain, self.preset), self.mask_noise)
        resolved = overlay(base, self.config, plain)
        assert isinstance(resolved, SynthConfig)
        return resolved

    def run(self) -> None:
        from vsrd.validation import check_synth_options, ensure_output_folder

        config = self.resolved()
        check_synth_options(config)
        ensure_output_folder(self.root, "--root")
        summary = generate_sequence(self.root, config)
        print(
            f"{summary.sequence}: {summary.frames} frames, {summary.cars} cars "
            f"({summary.moving_cars} moving) in {summary.seconds:.1f} s -> {summary.root}"
        )
