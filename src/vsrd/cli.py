"""The command line: ``vsrd <command> --help``. The only module that turns configs into calls."""

from __future__ import annotations

import contextlib
import importlib
import io
import logging
import re
import sys
from typing import Annotated, Any, Union

import tyro

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("demo", "vsrd.commands.demo", "Demo"),
    ("synth", "vsrd.commands.synth", "Synth"),
    ("export-gt", "vsrd.commands.export_gt", "ExportGt"),
    ("autolabel", "vsrd.commands.autolabel", "Autolabel"),
    ("evaluate", "vsrd.commands.evaluate", "Evaluate"),
    ("train", "vsrd.commands.train", "Train"),
    ("detect", "vsrd.commands.detect", "Detect"),
    ("visualize", "vsrd.commands.visualize", "Visualize"),
    ("view", "vsrd.commands.view", "View"),
    ("export", "vsrd.commands.export", "Export"),
)
"""(subcommand, module, dataclass with a ``run()`` method)."""


def _command_types() -> list[Any]:
    types = []
    for name, module_name, class_name in COMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name == module_name:  # command not built yet
                continue
            raise
        command = getattr(module, class_name)
        types.append(Annotated[command, tyro.conf.subcommand(name)])
    return types


def _command_name(argv: list[str]) -> str | None:
    """The subcommand: the first argument that is no option, if it names a command."""
    names = {name for name, _, _ in COMMANDS}
    first = next((arg for arg in argv if not arg.startswith("-")), None)
    return first if first in names else None


def fail(command: str | None, message: str) -> None:
    """Print ``vsrd <command>: error: <message>`` (one line) to stderr and exit with status 2."""
    from vsrd.validation import one_line

    prefix = f"vsrd {command}" if command else "vsrd"
    print(f"{prefix}: error: {one_line(message)}", file=sys.stderr)
    raise SystemExit(2)


def _parse_error_line(text: str) -> str:
    """One line from tyro's boxed parse error: the missing options, else its first sentences."""
    frame = " |+\u2502\u256d\u256e\u2570\u256f"
    lines = [line.strip().strip(frame).strip() for line in text.splitlines()]
    lines = [re.sub(r"^[-\u2500]+\s+|\s+[-\u2500]+$", "", line) for line in lines]  # box titles
    lines = [
        line for line in lines
        if line and not set(line) <= set(frame + "-\u2500") and "--help" not in line
        and "helptext" not in line
    ]
    missing = [re.match(r"(--[A-Za-z][\w.-]*)", line) for line in lines]
    if any("Missing" in line for line in lines) and any(missing):
        options = ", ".join(dict.fromkeys(m.group(1) for m in missing if m))
        return f"missing required option {options} (see --help)"
    details = lines[1:4] if len(lines) > 1 else lines  # the first line is the box's title
    return " ".join(details) or "invalid arguments (see --help)"


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``vsrd`` console script.

    Bad input ends in one line ``vsrd <command>: error: ...`` on stderr and exit status 2: a
    command's :class:`DataError` or :class:`UsageError`, an output it cannot write (``OSError``),
    or arguments the parser refuses.
    """
    from vsrd.data.kitti_labels import LabelFormatError
    from vsrd.data.sequence import DataError
    from vsrd.validation import UsageError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    arguments = sys.argv[1:] if argv is None else list(argv)
    name = _command_name(arguments)
    types = _command_types()
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            command = tyro.cli(
                Union[tuple(types)] if len(types) > 1 else types[0],  # type: ignore[valid-type]
                args=arguments,
                prog="vsrd",
                description="vsrd: 3D car labels from 2D instance masks of posed videos (VSRD, CVPR 2024).",
            )
    except SystemExit as exit_:
        if exit_.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        fail(name, _parse_error_line(captured.getvalue()))
    sys.stderr.write(captured.getvalue())
    try:
        command.run()
    except (DataError, LabelFormatError, UsageError) as error:
        fail(name, str(error))
    except OSError as error:
        if error.filename is None:
            fail(name, str(error))
        fail(name, f"cannot write or read {error.filename}: {error.strerror or error}")
