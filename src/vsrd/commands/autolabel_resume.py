"""Resuming ``vsrd autolabel`` safely: one output folder holds one run's configuration.

A rerun into the same ``--out`` skips finished targets, which is only right when the folder was
made with the same resolved configuration (preset, ``--steps``) and, per sequence, the same
``--frames`` range (another range groups frames into other targets). ``OUT/config.json`` holds
the configuration (written by the run) and ``OUT/run.json`` the frame range per sequence
(``{"<sequence>": "a:b" or null}``). Once the folder holds finished target records, a mismatch is refused unless ``--overwrite`` is
given, which
deletes the folder's earlier autolabel outputs and starts afresh. A folder made before an upgrade
resumes when the options added since hold their defaults and the rest matches (fields that
change only speed and memory, :data:`RESULT_NEUTRAL`, never block a resume). A run that fails before it
finished a target removes the ``config.json`` / ``run.json`` it created, so it leaves no
half-way output.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from vsrd.autolabel.config import PAPER_RESIDUAL_CUTOFF
from vsrd.data.sequence import DataError

CONFIG_FILE = "config.json"
RUN_FILE = "run.json"
OUTPUT_FOLDERS = ("labels", "targets", "labels_per_target", "fusion")


def _exact_enough_cutoff(value: object) -> bool:
    """A residual soft-min cutoff that changes the scene SDF by float round-off only: none, or
    at least ``paper``'s (:data:`~vsrd.autolabel.config.PAPER_RESIDUAL_CUTOFF`)."""
    return value is None or (isinstance(value, (int, float)) and value >= PAPER_RESIDUAL_CUTOFF)


RESULT_NEUTRAL = {
    "render.ray_chunk": lambda old, new: True,
    "render.chunk_threads": lambda old, new: True,
    "render.compiled_residual": lambda old, new: True,
    "render.residual_softmin_cutoff":
        lambda old, new: _exact_enough_cutoff(old) and _exact_enough_cutoff(new),
    "robust.track_fusion": lambda old, new: "none" not in (old, new),
    "robust.track_fusion_confidence": lambda old, new: True,
    "robust.track_fusion_moving_vote": lambda old, new: True,
}
"""Configuration fields that change no target's labels (beyond float round-off): memory and
speed, or only the fusion done once the plan is labeled; each with a test of which old and new
values are interchangeable: a resume may differ there. ``render.ray_chunk`` back-propagates
the same loss in pieces (losses equal to 4e-6 relative), ``render.chunk_threads`` several
pieces at once (the same floats as one thread), ``render.compiled_residual`` the same field
through a compiled kernel (float round-off); a residual cutoff of 20 or more (``paper``'s)
moves the scene SDF by at most 4e-8 m (bench/autolabel_speed.md). Track fusion changes no target's fit, only the fused
labels written once the plan is labeled: a folder fused one way (``robust.track_fusion``
"medoid" or "medoid-masks", any ``track_fusion_confidence`` or ``track_fusion_moving_vote``)
resumes with the other and is fused again, which is how a finished folder is re-fused; fusion
on or off stays a difference (the per-target labels are in another folder)."""

_ABSENT = object()


def _field_defaults(config: object) -> object:
    """The class default of every field of a (nested) dataclass configuration, as JSON values;
    fields without a default map to a value nothing equals."""
    if not dataclasses.is_dataclass(config):
        return _ABSENT
    defaults = {}
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            defaults[field.name] = _field_defaults(value)
        elif field.default is not dataclasses.MISSING:
            defaults[field.name] = json.loads(json.dumps(field.default))
        elif field.default_factory is not dataclasses.MISSING:
            defaults[field.name] = json.loads(json.dumps(field.default_factory()))
        else:
            defaults[field.name] = _ABSENT
    return defaults


def _differences(old: object, new: object, defaults: object = _ABSENT, path: str = "") -> list[str]:
    """Dotted paths where two JSON configurations differ. A key the old one lacks is no
    difference when the new value is that field's class default (an option added by an upgrade,
    whose default keeps the earlier behaviour), nor are :data:`RESULT_NEUTRAL` paths whose old and
    new values are interchangeable."""
    if path in RESULT_NEUTRAL and RESULT_NEUTRAL[path](old, new):
        return []
    if isinstance(old, dict) and isinstance(new, dict):
        found = []
        for key in sorted(set(old) | set(new), key=str):
            default = defaults.get(key, _ABSENT) if isinstance(defaults, dict) else _ABSENT
            child = f"{path}.{key}" if path else str(key)
            if key not in old and new.get(key) == default:
                continue
            found += _differences(old.get(key), new.get(key), default, child)
        return found
    return [] if old == new else [path or "(all)"]


def _records(folder: Path) -> bool:
    """Whether a finished target record lies under ``folder``."""
    return folder.is_dir() and any(folder.rglob("*.json"))


def _read_json(path: Path) -> object:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise DataError(f"{path}: unreadable ({error}); use --overwrite to start afresh") from None


def check_resume(out: Path, config: object, sequence: str, frames: str | None, overwrite: bool) -> bool:
    """Refuse (or, with ``overwrite``, clear) an output folder made by a different run.

    Options added to the configuration since the folder was made do not count as a difference
    while they hold their class defaults, nor do :data:`RESULT_NEUTRAL` fields.

    Args:
        out: the output folder.
        config: the run's resolved configuration (an ``AutolabelConfig``).
        sequence: the sequence name.
        frames: the ``--frames`` text (None: all frames).
        overwrite: delete earlier outputs (config.json, run.json, labels/, targets/) instead.

    Returns:
        Whether ``config.json`` existed before (False: this run creates it).

    Raises:
        DataError: the folder holds a run with another configuration or frame range.
    """
    out = Path(out)
    config_path, run_path = out / CONFIG_FILE, out / RUN_FILE
    if overwrite:
        for name in OUTPUT_FOLDERS:
            shutil.rmtree(out / name, ignore_errors=True)
        config_path.unlink(missing_ok=True)
        run_path.unlink(missing_ok=True)
        return False
    existed = config_path.is_file()
    if existed and _records(out / "targets"):
        changed = _differences(_read_json(config_path), json.loads(json.dumps(config.to_dict())),
                               _field_defaults(config))
        if changed:
            shown = ", ".join(changed[:4]) + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
            raise DataError(
                f"{config_path}: the output folder holds a run with another configuration "
                f"(differs in {shown}); use another --out, the same preset and options, or "
                "--overwrite to start afresh"
            )
    runs = _read_json(run_path) if run_path.is_file() else {}
    if not isinstance(runs, dict):
        raise DataError(f"{run_path}: expected a JSON object; use --overwrite to start afresh")
    if sequence in runs and runs[sequence] != frames and _records(out / "targets" / sequence):
        raise DataError(
            f"{run_path}: {sequence} was labelled here with --frames {runs[sequence] or '(all)'}, "
            f"not {frames or '(all)'}; use another --out, the same --frames, or --overwrite"
        )
    return existed


def record_run(out: Path, sequence: str, frames: str | None) -> None:
    """Note the sequence's frame range in ``OUT/run.json``."""
    from vsrd.files import write_text_atomic

    run_path = Path(out) / RUN_FILE
    runs = _read_json(run_path) if run_path.is_file() else {}
    runs[sequence] = frames
    write_text_atomic(run_path, json.dumps(runs, indent=1, sort_keys=True) + "\n")


def forget_failed_run(out: Path, config_existed: bool) -> None:
    """After a failure: remove the config.json / run.json this run created if it finished no
    target (no record under ``targets/``)."""
    out = Path(out)
    if config_existed or _records(out / "targets"):
        return
    (out / CONFIG_FILE).unlink(missing_ok=True)
    (out / RUN_FILE).unlink(missing_ok=True)
