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
import sys
from pathlib import Path

__all__ = [
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_BAD_INPUT",
    "EXIT_INTERRUPTED",
    "BadInput",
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
]

EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class BadInput(Exception):
    """The user's input is at fault: one line on stderr, exit code 2."""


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


def run_command(prog: str, args, commands: dict, loggers: tuple) -> int:
    """Run ``commands[args.command](args)`` with the libraries' logging on stderr and the exit-code rules.

    Bad input (:class:`BadInput`, any ``PlaneMeshError``) gives one stderr line and exit 2; anything
    unexpected a short message and exit 1; ``-v`` re-raises.  The loggers are restored afterwards
    (``main()`` is also called in-process).
    """
    from planemesh.errors import PlaneMeshError

    level = logging.INFO if args.verbose else (logging.ERROR if args.quiet else logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{prog}: %(levelname)s: %(message)s"))
    logs = [logging.getLogger(name) for name in loggers]
    saved = [(lg.handlers[:], lg.level, lg.propagate) for lg in logs]
    for lg in logs:
        lg.handlers[:] = [handler]
        lg.setLevel(level)
        lg.propagate = False
    try:
        return commands[args.command](args)
    except (BadInput, PlaneMeshError) as exc:
        if args.verbose:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"{prog} {args.command}: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # unexpected: short message unless -v
        if args.verbose:
            raise
        print(
            f"{prog} {args.command}: internal error: {type(exc).__name__}: {exc} (run with -v for details)",
            file=sys.stderr,
        )
        return EXIT_FAILURE
    finally:
        for lg, (h, lv, pr) in zip(logs, saved):
            lg.handlers[:], lg.level, lg.propagate = h, lv, pr
