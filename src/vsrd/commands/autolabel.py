"""``vsrd autolabel``: 3D pseudo labels of a sequence from its 2D instance masks and poses."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from vsrd.autolabel.config import PRESETS, AutolabelConfig, fast_preset
from vsrd.data.sequence import DataError

AutolabelPreset = tyro.extras.subcommand_type_from_defaults(
    {name: make() for name, make in PRESETS.items()}, prefix_names=False,
    descriptions={"fast": "the default: seconds per target",
                  "paper": "the released code's values (hours per target on a CPU)",
                  "quick": "tiny, for smoke runs",
                  "robust": "fast + the pieces for segmenter masks and odometry poses"},
)
"""An :class:`~vsrd.autolabel.config.AutolabelConfig` on the command line: a preset chosen by a
subcommand (``fast``, the default; ``paper``; ``quick``) whose every field can be overridden,
e.g. ``vsrd autolabel --root R --out O quick --config.optim.steps 10``."""


def parse_frames(text: str | None) -> tuple[int, int] | None:
    """``"a:b"`` -> (a, b), frames a <= index < b; either side may be empty (open)."""
    if text is None:
        return None
    start, sep, stop = text.partition(":")
    if not sep:
        raise ValueError(f"--frames expects a:b, got {text!r}")
    try:
        return (int(start) if start else 0, int(stop) if stop else sys.maxsize)
    except ValueError:
        raise ValueError(f"--frames expects integers a:b, got {text!r}") from None


def parse_shard(text: str | None, environ: dict[str, str]) -> tuple[int, int]:
    """``"i/n"`` -> (i, n); without it, torchrun's RANK / WORLD_SIZE; else (0, 1)."""
    if text is not None:
        index, sep, count = text.partition("/")
        try:
            shard = (int(index), int(count))
        except ValueError:
            raise ValueError(f"--shard expects i/n, got {text!r}") from None
        if not sep or not 0 <= shard[0] < shard[1]:
            raise ValueError(f"--shard expects i/n with 0 <= i < n, got {text!r}")
        return shard
    if "WORLD_SIZE" in environ:
        return (int(environ.get("RANK", "0")), int(environ["WORLD_SIZE"]))
    return (0, 1)


def resolve_device(device: str, environ: dict[str, str]) -> str:
    """``cuda`` becomes ``cuda:LOCAL_RANK`` under torchrun; a missing GPU is a clear error."""
    if device == "cuda":
        import torch

        if not torch.cuda.is_available():
            raise ValueError("--device cuda requested but no CUDA device is available")
        return f"cuda:{int(environ.get('LOCAL_RANK', '0'))}"
    return device


@dataclass(frozen=True)
class Autolabel:
    """Optimise 3D boxes of the cars of a sequence from 2D instance masks (never reads 3D boxes)."""

    root: Path
    """Dataset root: a KITTI-360 root (with --sequence) or a plain sequence folder."""
    out: Path
    """Output folder: OUT/labels/SEQUENCE/<frame>.txt, OUT/targets/SEQUENCE/<frame>.json, OUT/config.json."""
    sequence: str | None = None
    """KITTI-360 sequence name, e.g. 2013_05_28_drive_0000_sync (not needed for a plain folder)."""
    frames: str | None = None
    """Only use frames a <= index < b, written a:b (either side may be empty)."""
    device: Literal["cpu", "cuda"] = "cpu"
    """Where to optimise; under torchrun, cuda means cuda:LOCAL_RANK."""
    shard: str | None = None
    """Label only targets whose index is i modulo n, written i/n (default: torchrun RANK/WORLD_SIZE)."""
    max_targets: int | None = None
    """Label at most this many targets of this shard (the first ones; see --spread-targets)."""
    spread_targets: bool = False
    """With --max-targets: pick targets spread evenly over the sequence instead of the first ones."""
    progress: bool = True
    """Show a progress bar (--no-progress: none)."""
    threads: int | None = None
    """torch intra-op threads of this process (default: OMP_NUM_THREADS, else 1: labeling's small kernels run
    slower on more threads; use more processes, torchrun or --shard, for more cores)."""
    overwrite: bool = False
    """Delete this output folder's earlier autolabel outputs (config.json, run.json, labels/,
    targets/, and with track fusion labels_per_target/ and fusion/) and start afresh; without
    it a folder made with another configuration or --frames is refused (a matching one
    resumes)."""
    config: AutolabelPreset = field(default_factory=fast_preset)  # type: ignore[valid-type]
    """Labeling configuration: a preset subcommand (fast, paper, quick, robust; default fast)
    whose fields can all be overridden, e.g. `quick --config.optim.steps 10` (the preset name is
    given after the options above)."""

    def run(self) -> None:
        from vsrd.autolabel.run import label_sequence, restrict_frames
        from vsrd.data.folder import open_sequence
        from vsrd.threads import LABELING_THREAD_CAP, configure_threads

        from vsrd.commands.autolabel_resume import check_resume, forget_failed_run, record_run
        from vsrd.validation import ensure_output_folder

        try:
            configure_threads(self.threads, cap=LABELING_THREAD_CAP)
            frames = parse_frames(self.frames)
            shard = parse_shard(self.shard, dict(os.environ))
            device = resolve_device(self.device, dict(os.environ))
            if self.max_targets is not None and self.max_targets < 0:
                raise ValueError("--max-targets must be >= 0")
            config: AutolabelConfig = self.config
            sequence = restrict_frames(open_sequence(self.root, self.sequence), frames)
            ensure_output_folder(self.out)
            config_existed = check_resume(self.out, config, sequence.name, self.frames,
                                          self.overwrite)
        except (DataError, ValueError, FileNotFoundError) as error:
            print(f"vsrd autolabel: error: {error}", file=sys.stderr)
            raise SystemExit(2) from None
        try:
            record_run(self.out, sequence.name, self.frames)
            summary = label_sequence(
                sequence, self.out, config, device=device, shard=shard,
                max_targets=self.max_targets, progress=self.progress, spread=self.spread_targets,
            )
            if (summary.targets == 0 and not summary.skipped and shard == (0, 1)
                    and self.max_targets is None):
                raise DataError(
                    f"{sequence.name}: no car instance to label in any of its "
                    f"{len(sequence.frames)} frames (instance maps of "
                    f"{sequence.frames[0].instance_path.parent})"
                )
        except BaseException as error:
            forget_failed_run(self.out, config_existed)
            if isinstance(error, (DataError, ValueError, FileNotFoundError)):
                print(f"vsrd autolabel: error: {error}", file=sys.stderr)
                raise SystemExit(2) from None
            raise
        fusion = ""
        if config.robust.track_fusion != "none":
            fusion = ("; labels fused over the targets" if summary.fused else
                      "; labels not fused yet: the shard that finishes last fuses them")
        print(
            f"{sequence.name}: shard {shard[0]}/{shard[1]}: {summary.labeled} targets labeled, "
            f"{summary.existing} already done, {len(summary.skipped)} groups skipped "
            f"(too few sources); outputs in {self.out}{fusion}"
        )

