"""The ``preint`` program: its parser, made of the commands' own, and the run of one command
in a worker thread, with errors as one line and exit status 2."""
import argparse
import os
import re
import signal
import sys
import threading

from . import animate, compare, example, presets, render, view
from .errors import error_message, one_line
from .output import remove_temp_files


#: what argparse takes for a negative number rather than a flag: its own pattern misses an
#: exponent (``--clip 1 0 0 -5e-1``, ``--range -1e2 2e2`` were refused as unknown flags)
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (``preint: error: ...``, exit 2), not a usage
    block, and negative numbers with an exponent read as numbers."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        sys.stderr.write(f"preint: error: {one_line(message.splitlines()[0]) if message else 'bad arguments'} "
                         f"(see {self.prog} --help)\n")
        sys.exit(2)


#: The commands, each a module with ``add_parser(subparsers)`` and ``run(args)``: a new
#: command is a module and an entry
COMMANDS = {"render": render, "compare": compare, "animate": animate, "view": view, "example": example,
            "presets": presets}


def parser():
    """The program's parser: each command's own, under one."""
    ap = Parser(prog="preint", description="Pre-integrated volume rendering with Mitsuba 3")
    sub = ap.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub).set_defaults(func=command.run)
    return ap


def main(argv=None):
    args = parser().parse_args(argv)
    return run_interruptible(lambda: args.func(args))


EXIT_CODES = {signal.SIGINT: 130, signal.SIGTERM: 143}


def run_interruptible(work):
    """Run ``work`` in a worker thread; errors become one line and exit 2.  SIGINT and
    SIGTERM are handled here, in the main thread, at once (a Dr.Jit kernel does not return
    to Python until it is done): the temporary outputs are removed, one line is printed and
    the process exits with 128 + the signal, with no traceback and no partial file."""
    outcome = {}

    def target():
        try:
            work()
            outcome["rc"] = 0
        except BaseException as e:   # noqa: BLE001  (reported as one line below)
            outcome["error"] = e

    def on_signal(signum, frame):
        remove_temp_files()
        name = signal.Signals(signum).name
        sys.stderr.write(f"preint: interrupted by {name}, nothing written\n")
        sys.stderr.flush()
        os._exit(EXIT_CODES.get(signum, 128 + signum))

    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:
        for sig in EXIT_CODES:
            previous[sig] = signal.signal(sig, on_signal)
    try:
        worker = threading.Thread(target=target, name="preint-render", daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(0.1)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    e = outcome.get("error")
    if e is None:
        return outcome.get("rc", 0)
    if isinstance(e, BrokenPipeError):       # `preint presets | head`: the reader left, nothing to say
        try:
            sys.stdout = open(os.devnull, "w")   # and no second complaint at interpreter exit
        except OSError:
            pass
        return 0
    if isinstance(e, MemoryError):
        print("preint: error: out of memory", file=sys.stderr)
    else:
        message = one_line(error_message(e))   # the integrator's own "preint: ..." is the program's name here
        print(f"preint: error: {message[len('preint: '):] if message.startswith('preint: ') else message}",
              file=sys.stderr)
    return 2
