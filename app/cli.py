"""The ``omnisfm`` command line: argparse with one module per subcommand in app/commands/.

Each command module exposes ``register(subparsers)``, which adds its parser and sets
``func=run`` (``run(args) -> int``). Add a command by one line in :data:`COMMANDS` (module names, imported
when the parser is built).
Errors map to the exit codes of ``docs/conventions.md``: InputError and usage errors -> 2,
EstimationError -> 3, KeyboardInterrupt -> 130, each as one ``error: ...`` line on stderr. A file-system
error no check foresaw (an OSError, a symbolic-link loop) and exhausted memory are exit 2 with an
``error:`` line too, never a traceback. This module imports only the standard library at import time,
so that a Ctrl+C while the commands' modules load is still exit 130.
"""

from __future__ import annotations

import _thread
import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from core.errors import EstimationError, InputError
from core.parallel import one_numeric_thread_per_process

#: the command modules (names, or modules), in the order of ``omnisfm --help``
COMMANDS = [f"app.commands.{name}"
            for name in ("gui", "lines", "export", "autocalibrate", "reconstruct", "undistort")]

EXIT_OK, EXIT_INPUT, EXIT_ESTIMATION, EXIT_INTERRUPTED = 0, 2, 3, 130


class UsageError(InputError):
    """A bad command line (unknown option, missing argument)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse would print usage and exit; we raise instead
        raise UsageError(f"{message} (see '{self.prog} --help')")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    from core import __version__

    parser = _Parser(prog="omnisfm", description="Autocalibration and structure from motion for "
                     "very wide fish-eye and catadioptric cameras.")
    parser.add_argument("--version", action="version", version=f"omnisfm {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in COMMANDS:
        (importlib.import_module(module) if isinstance(module, str) else module).register(sub)
    return parser


def _error(message: str, code: int) -> int:
    first = str(message).strip().splitlines()[0] if str(message).strip() else "failed"
    print(f"error: {first}", file=sys.stderr)
    return code


def absolute_paths(args: argparse.Namespace) -> argparse.Namespace:
    """The one path rule: every path of the command line is made absolute against the current folder once,
    here (links kept, not resolved), so that no later step resolves it against another folder (a project's,
    an image folder's). ``omnisfm reconstruct imgdir`` failed on 'imgdir/imgdir/...' before."""
    for name, value in vars(args).items():
        if isinstance(value, Path):
            setattr(args, name, Path(os.path.abspath(value)))
        elif isinstance(value, list) and value and all(isinstance(v, Path) for v in value):
            setattr(args, name, [Path(os.path.abspath(v)) for v in value])
    return args


def _interrupt_again(unraisable) -> None:
    """``sys.unraisablehook`` of the command's process: a Ctrl+C that arrived while Python ran a callback on the
    side (importlib's module-lock weakref callback while a command's modules load) is printed as "Exception
    ignored" and lost, and the command would run on to exit 0; it is delivered again to the main thread instead (5 ms
    later, from a timer's thread), where it ends the command as any Ctrl+C does (exit 130). Every other
    unraisable exception goes to Python's own hook."""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        # from a timer's thread, a moment later: raised here, in the hook, it would be ignored again
        threading.Timer(0.005, _thread.interrupt_main).start()
    else:
        sys.__unraisablehook__(unraisable)


def main(argv: list[str] | None = None) -> int:
    """Run the command line (``argv`` None: the process's own, ``sys.argv[1:]``); returns the exit code."""
    if argv is None:  # the process is the command's: no Ctrl+C may be lost in a callback
        sys.unraisablehook = _interrupt_again
    try:
        one_numeric_thread_per_process()   # before numpy is imported: it is not, at this point (test_cli_threads)
        parser = build_parser()
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # --help and --version end here
            return int(exc.code or 0) if not isinstance(exc.code, str) else EXIT_INPUT
        if args.command is None:
            names = ", ".join(getattr(m, "__name__", m).rsplit(".", 1)[-1] for m in COMMANDS)
            raise UsageError(f"a command is required (one of: {names}; see 'omnisfm --help')")
        return int(args.func(absolute_paths(args)) or 0)
    except EstimationError as exc:
        return _error(str(exc), EXIT_ESTIMATION)
    except InputError as exc:
        return _error(str(exc), EXIT_INPUT)
    except KeyboardInterrupt:
        if argv is None:  # the process ends now: a second Ctrl+C must not break its exit
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        print("error: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:
        from core.io.atomic import os_error_text

        return _error(os_error_text(exc), EXIT_INPUT)
    except RuntimeError as exc:
        if not str(exc).startswith("Symlink loop from"):  # how Python 3.11's Path.resolve reports a loop
            raise
        return _error(f"{str(exc).removeprefix('Symlink loop from ').strip(chr(39))}: is a symbolic link loop",
                      EXIT_INPUT)
    except MemoryError:
        return _error("out of memory: the input needs more memory than this machine has", EXIT_INPUT)


if __name__ == "__main__":
    sys.exit(main())
