"""``rlff-capture``: the one command a lab user types.

Every subcommand is a module of :mod:`acquisition.commands` with ``COMMAND``,
``add_parser(sub)`` and ``run(args) -> exit code``; adding a module adds the subcommand.
Exit codes: see :mod:`acquisition.exitcodes`.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from rich.markup import escape

import acquisition.commands
from acquisition.config import ConfigError
from acquisition.exitcodes import (
    EXIT_ABORTED,
    EXIT_CONFIG,
    EXIT_FILE,
    EXIT_INTERRUPTED,
    console,
)
from acquisition.orchestrator import StorageError
from drivers.errors import DriverError
from rlff.lytro.container import LfrFormatError
from rlff.lytro.metadata import MetadataError
from rlff.session import SessionFileError

#: Errors that mean "this file is unreadable or damaged" (exit 4): the session file, the LFR
#: container, its frame metadata. (A calibration that does not fit the picture is a usage
#: error, exit 2.)
FILE_ERRORS = (SessionFileError, LfrFormatError, MetadataError, FileNotFoundError,
               FileExistsError)

# The order of `rlff-capture --help`: the session commands first, then the analysis ones.
FIRST = ("run", "plan", "info", "recover", "emulate", "doctor")


def command_modules() -> list[ModuleType]:
    """The subcommand modules in :mod:`acquisition.commands`, in help order."""
    names = [m.name for m in pkgutil.iter_modules(acquisition.commands.__path__)]
    names.sort(key=lambda n: (FIRST.index(n) if n in FIRST else len(FIRST), n))
    return [importlib.import_module(f"acquisition.commands.{n}") for n in names]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser; each subcommand's parser carries its ``run`` as ``args.run``."""
    p = argparse.ArgumentParser(prog="rlff-capture", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True)
    for module in command_modules():
        module.add_parser(sub)
        sub.choices[module.COMMAND].set_defaults(run=module.run)
    return p


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("rlff-capture")
    except metadata.PackageNotFoundError:
        return "0+unknown (not installed)"


def _one_line(error: BaseException) -> str:
    """The message on one line, escaped so brackets in it are not read as rich markup."""
    return escape(" ".join(str(error).split()))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except ConfigError as e:
        console.print(f"[red]config error[/]: {_one_line(e)}", highlight=False)
        return EXIT_CONFIG
    except FILE_ERRORS as e:
        console.print(f"[red]file error[/] ({type(e).__name__}): {_one_line(e)}",
                      highlight=False)
        return EXIT_FILE
    except DriverError as e:
        console.print(f"[red]hardware error[/] ({type(e).__name__}): {_one_line(e)}",
                      highlight=False)
        return EXIT_ABORTED
    except StorageError as e:
        console.print(f"[red]storage error[/]: {_one_line(e)}", highlight=False)
        return EXIT_ABORTED
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/]")
        return EXIT_INTERRUPTED
    except ValueError as e:  # ResumeError, RecoverError and other named input problems
        console.print(f"[red]error[/]: {_one_line(e)}", highlight=False)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(main())
