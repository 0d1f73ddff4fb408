"""The ``warpfit`` command line: argparse subcommands, one line per error, exit 2 on bad input.

Each subcommand lives in ``warpfit/commands/<name>.py`` and provides ``add_parser(subparsers)`` (argparse
only, no heavy imports) and ``run(args) -> int``.

Where imports are lazy, and why (the one place that says so): a command's ``run`` imports the package modules it
needs, so ``warpfit --help`` and ``warpfit COMMAND --help`` never load NumPy, OpenCV or Warp; ``import warpfit``
exports its names lazily (``warpfit/__init__.py``); the launchers in ``warpfit.ops`` load their kernel modules at
first use (``warpfit.runtime.kernels``), so importing the package never imports Warp. Everywhere else imports are
at the top of the module.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from . import __version__
from .errors import as_warpfit_error

# order shown in --help: the pipeline's order
COMMANDS = ["demo", "model", "synth", "cameras", "masks", "check", "hull", "fit", "merge", "export"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="warpfit",
        description="Fit an open PCA body model to calibrated multi-view silhouettes (Warp kernels, CPU or CUDA).",
    )
    parser.add_argument("--version", action="version", version=f"warpfit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"warpfit.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"warpfit.commands.{name}":
                continue  # a command not built yet in this checkout
            raise
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        with warnings.catch_warnings():
            _show_warning.default = warnings.showwarning
            warnings.showwarning = _show_warning
            return int(args._run(args) or 0)
    except BrokenPipeError:
        # the reader of stdout went away (``| head``): stop quietly, and point stdout at /dev/null so the
        # interpreter's flush at exit cannot fail again
        _silence_stdout()
        return 141  # what a shell reports for a process ended by SIGPIPE
    except KeyboardInterrupt:
        print("warpfit: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        err = as_warpfit_error(exc)  # OS, decode, memory and parse failures: one line too; others are bugs
        if err is None:
            raise
        msg = " ".join(str(err).split())  # one line, always
        print(f"warpfit: error: {msg}", file=sys.stderr)
        return 2


def _silence_stdout() -> None:
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # stdout without a file descriptor (captured by a test)
        pass


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """warpfit's warnings as one line each, ``warpfit: warning: <message>``; others as Python shows them."""
    if "warpfit" not in str(filename):
        return _show_warning.default(message, category, filename, lineno, file, line)
    msg = " ".join(str(message).split())
    print(f"warpfit: warning: {msg}", file=file or sys.stderr)


_show_warning.default = warnings.showwarning


if __name__ == "__main__":
    sys.exit(main())
