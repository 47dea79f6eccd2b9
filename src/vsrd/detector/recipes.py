"""Training recipes: the network, input size and optimisation that ``vsrd train`` starts from.

- ``gpu`` (the default of ``vsrd train``): full-resolution KITTI-360 (1408x376), pretrained
  EfficientNet-Lite0 with BatchNorm trained, batch 16, 20,000 steps, AdamW 1e-3 with 500
  warm-up steps, default augmentation, 4 loader workers, bfloat16 autocast. **Not measured**
  (no GPU was lent to this project's benchmark); its sizes follow the CenterNet / MonoFlex
  family's usual budgets.
- ``cpu``: what trains on a 2-core CPU in minutes: inputs a quarter of KITTI-360's full
  resolution (``image_scale=0.25``: 352x94, padded to 352x96; the benchmark's half-resolution
  synthetic data uses 0.5 for the same input size), pretrained EfficientNet-Lite0 with its
  BatchNorm trained, batch 4, AdamW **3e-3** with 50 warm-up steps and cosine decay, **600**
  steps, default augmentation (scale, shift, consistent horizontal flip), decoded images cached
  in memory and loaded in the main process. Measured on the synthetic benchmark
  (``bench/detector.md``, section 2): at 300 steps, BatchNorm trained instead of frozen took
  ground-truth AP_BEV@0.3 Easy from 19.3 to 32.2, and learning rate 3e-3 instead of 1e-3 from
  32.2 to 40.5 (one seed each; over 3 seeds the recipe reaches 32.9 ± 5.4 Easy, 40.7 ± 2.5
  Hard); 600 steps instead of 300 took it to 59.0 and 42.6 at seeds 0 and 1 (section 4).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from vsrd.detector.config import DetectorConfig, InputConfig, TrainConfig

RecipeName = Literal["gpu", "cpu"]


@dataclass(frozen=True)
class Recipe:
    """Defaults of one training setting."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


CPU_STEPS = 600
"""Steps of the CPU recipe (10 epochs of the benchmark's 240 ground-truth frames; 300 measured
clearly worse, ``bench/detector.md`` section 4)."""

RECIPES: dict[str, Recipe] = {
    "gpu": Recipe(
        detector=DetectorConfig(input=InputConfig(image_scale=1.0)),
        train=TrainConfig(steps=20000, batch_size=16, learning_rate=1e-3, warmup_steps=500,
                          workers=4, checkpoint_every=1000),
    ),
    "cpu": Recipe(
        detector=DetectorConfig(input=InputConfig(image_scale=0.25)),
        train=TrainConfig(steps=CPU_STEPS, batch_size=4, learning_rate=3e-3, warmup_steps=50,
                          workers=0, cache_images=True, log_every=25, checkpoint_every=250),
    ),
}
"""Recipe name -> defaults; the first is the default of ``vsrd train``."""


def recipe(name: str) -> Recipe:
    """The named recipe; a clear error for an unknown name."""
    if name not in RECIPES:
        raise ValueError(f"unknown recipe {name!r}; choose one of {', '.join(RECIPES)}")
    return RECIPES[name]
