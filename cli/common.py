"""What both command lines share: exit codes, argument types, common options, output checks, running a command.

Exit codes: 0 success, 2 bad input (one line on stderr naming the file and the field; no output
file is written), 1 unexpected failure, 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import logging
import math
import os
import sys
import threading
from pathlib import Path

__all__ = [
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_BAD_INPUT",
    "EXIT_INTERRUPTED",
    "BadInput",
    "Parser",
    "RaisingParser",
    "positive",
    "non_negative",
    "count",
    "at_least_one",
    "fraction",
    "add_common_options",
    "default_of",
    "check_outputs",
    "write_json",
    "run_command",
    "interrupted",
    "commit",
    "entrypoint",
]

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class BadInput(Exception):
    """The user's input is at fault: one line on stderr, exit code 2."""


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error (``prog: error: message``, exit 2) instead of usage plus error."""

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


class RaisingParser(Parser):
    """A parser whose errors raise :class:`BadInput` (``prog: message``): for commands run in-process."""

    def error(self, message: str):
        raise BadInput(f"{self.prog}: {message}")


def _number(text: str, *, lo: float, strict: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < lo or (strict and value == lo):
        raise argparse.ArgumentTypeError(f"expected a number {'>' if strict else '>='} {lo:g}, got {text!r}")
    return value


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    return _number(text, lo=0.0, strict=True)


def non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    return _number(text, lo=0.0, strict=False)


def fraction(text: str) -> float:
    """An argparse type: a number in (0, 1)."""
    v = positive(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1), got {text!r}")
    return v


def _integer(text: str, *, lo: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < lo:
        raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}")
    return value


def count(text: str) -> int:
    """An argparse type: an integer >= 0."""
    return _integer(text, lo=0)


def at_least_one(text: str) -> int:
    """An argparse type: an integer >= 1."""
    return _integer(text, lo=1)


def add_common_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar and no summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log details; show tracebacks")


def default_of(owner, name: str):
    """The default of field ``name`` of a config dataclass, or of keyword ``name`` of a function:
    the command lines read their defaults there instead of restating them."""
    if dataclasses.is_dataclass(owner):
        f = next(f for f in dataclasses.fields(owner) if f.name == name)
        return f.default_factory() if f.default is dataclasses.MISSING else f.default
    return inspect.signature(owner).parameters[name].default


def check_outputs(inputs: list[Path], outputs: list[Path]) -> None:
    """Refuse an output that is an input, or a folder."""
    from planemesh.io import same_file

    for out in outputs:
        for inp in inputs:
            if same_file(out, inp):
                raise BadInput(f"{out}: refusing to overwrite an input file")
        if out.exists() and out.is_dir():
            raise BadInput(f"{out}: is a directory")


def write_json(path, doc) -> None:
    """``doc`` as indented JSON, written atomically."""
    from planemesh.io import atomic_write

    atomic_write(path, lambda fh: fh.write(json.dumps(doc, indent=1).encode("utf-8")))


_INTERRUPTED = False


def _on_sigint(signum, frame):
    global _INTERRUPTED
    _INTERRUPTED = True
    raise KeyboardInterrupt


def interrupted() -> bool:
    """Whether SIGINT arrived during this command (even where a library swallowed the KeyboardInterrupt)."""
    return _INTERRUPTED


def commit(outputs) -> list:
    """Commit an :class:`planemesh.io.OutputSet` (or StagedFolder) unless the run was interrupted."""
    if _INTERRUPTED:
        raise KeyboardInterrupt
    return outputs.commit()


class _Held(logging.Handler):
    """Holds the libraries' log records until the command ends: printed when it succeeds, dropped
    when it fails (the error is then the one line on stderr), all shown with ``-v``."""

    def __init__(self, prog: str, live: bool):
        super().__init__()
        self.records: list[logging.LogRecord] = []
        self.live = live
        self.out = logging.StreamHandler(sys.stderr)
        self.out.setFormatter(logging.Formatter(f"{prog}: %(levelname)s: %(message)s"))

    def emit(self, record) -> None:
        if self.live:
            self.out.emit(record)
        else:
            self.records.append(record)

    def release(self) -> None:
        for r in self.records:
            self.out.emit(r)
        self.records.clear()


def run_command(prog: str, args, commands: dict, loggers: tuple) -> int:
    """Run ``commands[args.command](args)`` with the libraries' logging on stderr and the exit-code rules.

    Bad input (:class:`BadInput`, any ``PlaneMeshError``) gives one stderr line and exit 2; Ctrl-C one
    line and exit 130; anything unexpected a short message and exit 1; ``-v`` shows everything and
    re-raises.  Library warnings (logging, and Python warnings with ``-v``) are printed only when the
    command succeeds.  The loggers and the SIGINT handler are restored afterwards (``main()`` is also
    called in-process).
    """
    import signal
    import warnings

    from planemesh.errors import PlaneMeshError

    global _INTERRUPTED
    _INTERRUPTED = False
    level = logging.INFO if args.verbose else (logging.ERROR if args.quiet else logging.WARNING)
    held = _Held(prog, live=args.verbose)
    logs = [logging.getLogger(name) for name in loggers]
    saved = [(lg.handlers[:], lg.level, lg.propagate) for lg in logs]
    for lg in logs:
        lg.handlers[:] = [held]
        lg.setLevel(level)
        lg.propagate = False
    in_main = threading.current_thread() is threading.main_thread()
    old_sigint = signal.signal(signal.SIGINT, _on_sigint) if in_main else None
    try:
        with warnings.catch_warnings(record=not args.verbose):
            if not args.verbose:
                warnings.simplefilter("ignore")
            rc = commands[args.command](args)
        if _INTERRUPTED:
            raise KeyboardInterrupt
        held.release()
        return rc
    except (BadInput, PlaneMeshError) as exc:
        if args.verbose:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{prog} {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:
        note = str(exc).splitlines()[0] if str(exc) else ""
        print(f"{prog} {args.command}: interrupted{'; ' + note if note else ''}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # unexpected: short message unless -v
        if args.verbose:
            raise
        text = str(exc).splitlines()[0] if str(exc) else ""
        print(
            f"{prog} {args.command}: internal error: {type(exc).__name__}: {text} (run with -v for details)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    finally:
        if old_sigint is not None:
            signal.signal(signal.SIGINT, old_sigint)
        for lg, (h, lv, pr) in zip(logs, saved):
            lg.handlers[:], lg.level, lg.propagate = h, lv, pr


def entrypoint(main) -> None:
    """The console script: ``main()``'s exit code; after an interrupt the process ends at once
    (os._exit), so no worker thread or process outlives it into the interpreter's teardown."""
    try:
        rc = main()
    except KeyboardInterrupt:  # before the command's own handler was installed (imports, parsing)
        print(f"{Path(sys.argv[0]).name}: interrupted", file=sys.stderr)
        rc = EXIT_INTERRUPTED
    if rc == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)
