"""``vsrd synth``: write a synthetic KITTI-360-layout sequence that the KITTI-360 reader reads."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from vsrd.data.synthetic import DEFAULT_DEMO_CONFIG, SynthConfig, generate_sequence


@dataclass(frozen=True)
class Synth:
    """Generate a street drive (parked and moving cars, poles, trees, walls) as a KITTI-360 sequence:
    calibration, poses (cam0_to_world.txt, noisy if asked; cam0_to_world_true.txt, clean), RGB
    images, 16-bit instance maps and the 3D box XML (ground truth for evaluation only)."""

    root: Path
    """Dataset root to write (KITTI-360 layout); existing files of the same sequence are replaced."""
    sequence: int = 0
    """Sequence number: writes 2013_05_28_drive_{sequence:04d}_sync."""
    seed: int = 0
    """Random seed; the same options give byte-identical files."""
    frames: int = 60
    """Number of frames (about 1 m of driving per frame)."""
    parked_cars: int = 16
    """Cars parked along both sides of the road."""
    moving_cars: int = 2
    """Moving cars, alternating oncoming and ahead."""
    half_resolution: bool = False
    """Render 704x188 instead of 1408x376."""
    pose_noise_translation: float = 0.0
    """Std (m, per axis) of the noise on the poses written to cam0_to_world.txt."""
    pose_noise_rotation: float = 0.0
    """Std (degrees, per rotation-vector axis) of the pose noise."""
    mask_morphology_px: int = 0
    """Erode or dilate each car mask by a random radius in [-k, k] pixels."""
    mask_blur_px: float = 0.0
    """Blur (Gaussian sigma, pixels) and re-threshold each car mask."""
    mask_min_area_px: int = 0
    """Drop car masks smaller than this many pixels."""
    mask_drop_probability: float = 0.0
    """Drop each car mask of each frame with this probability."""
    demo: bool = False
    """Write the embedded demo scene (vsrd.data.synthetic.DEFAULT_DEMO_CONFIG) instead; only
    --root and --sequence apply then."""

    def config(self) -> SynthConfig:
        """The :class:`vsrd.data.synthetic.SynthConfig` these options describe."""
        if self.demo:
            return dataclasses.replace(DEFAULT_DEMO_CONFIG, sequence_number=self.sequence)
        return SynthConfig(
            seed=self.seed,
            sequence_number=self.sequence,
            frames=self.frames,
            parked_cars=self.parked_cars,
            moving_cars=self.moving_cars,
            half_resolution=self.half_resolution,
            pose_noise_translation=float(self.pose_noise_translation),
            pose_noise_rotation=float(self.pose_noise_rotation),
            mask_morphology_px=self.mask_morphology_px,
            mask_blur_px=float(self.mask_blur_px),
            mask_min_area_px=self.mask_min_area_px,
            mask_drop_probability=float(self.mask_drop_probability),
        )

    def run(self) -> None:
        from vsrd.validation import check_synth_options, ensure_output_folder

        check_synth_options(self)
        ensure_output_folder(self.root, "--root")
        summary = generate_sequence(self.root, self.config())
        print(
            f"{summary.sequence}: {summary.frames} frames, {summary.cars} cars "
            f"({summary.moving_cars} moving) in {summary.seconds:.1f} s -> {summary.root}"
        )
