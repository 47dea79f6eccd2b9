"""The command line: ``vsrd <command> --help``. The only module that turns configs into calls."""

from __future__ import annotations

import importlib
import logging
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
)
"""(subcommand, module, dataclass with a ``run()`` method)."""


def _command_types(argv: list[str]) -> list[Any]:
    """Each command as a tyro subcommand; a command with a ``cli_default(argv)`` classmethod
    (``train``: its ``--recipe``) takes its defaults from it."""
    types = []
    for name, module_name, class_name in COMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name == module_name:  # command not built yet
                continue
            raise
        command = getattr(module, class_name)
        if hasattr(command, "cli_default"):
            marker = tyro.conf.subcommand(name, default=command.cli_default(argv))
        else:
            marker = tyro.conf.subcommand(name)
        types.append(Annotated[command, marker])
    return types


def parse(argv: list[str] | None = None) -> Any:
    """The command (a dataclass with ``run()``) that ``argv`` (default: ``sys.argv[1:]``) names."""
    types = _command_types(sys.argv[1:] if argv is None else list(argv))
    return tyro.cli(
        Union[tuple(types)] if len(types) > 1 else types[0],  # type: ignore[valid-type]
        args=argv,
        prog="vsrd",
        description="vsrd: 3D car labels from 2D instance masks of posed videos (VSRD, CVPR 2024).",
    )


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``vsrd`` console script."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    parse(argv).run()
