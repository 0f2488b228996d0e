"""The ``rodshear`` command line.

Each subcommand lives in its own module ``pipeline/cli_<name>.py`` that provides
``add_arguments(parser)`` and ``run(args) -> int``; this file only dispatches and turns
the toolkit's own errors into one-line messages with exit code 2 (no traceback).
Everything a subcommand does is a call of the public Python API.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import re
import signal
import sys

from dem.errors import DEMError
from imaging.errors import ImagingError
from pipeline.errors import ConfigError

#: subcommand name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "init": ("pipeline.cli_init", "start a case folder from its photos -> case.toml"),
    "detect": ("pipeline.cli_detect", "detect rods in a specimen photo -> particles.csv"),
    "settle": ("pipeline.cli_settle", "settle a particle table in the model box -> settled state"),
    "shear": ("pipeline.cli_shear", "run the direct shear test on a settled state -> record, snapshots"),
    "track": ("pipeline.cli_track", "track every rod from the photo before shearing into a later photo"),
    "run": ("pipeline.cli_run", "run the whole chain on a case folder -> figures and report"),
    "export-lammps": ("pipeline.cli_export", "write a LAMMPS deck of the settled specimen's shear test"),
    "sweep": ("pipeline.cli_sweep", "run the model stages for every combination of parameters on Dask"),
    "calibrate": ("pipeline.cli_calibrate", "fit parameters so the model matches the apparatus record"),
}

EXIT_USER_ERROR = 2


class _Version(argparse.Action):
    """``--version``: the toolkit's version and git revision, the libraries its numbers depend
    on, and the machine (what a methods section cites); computed only when asked."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from dem.shear import git_revision, versions

        v = versions()
        rev = git_revision()
        libs = ", ".join(f"{k} {v[k]}" for k in ("python", "numpy", "scipy", "numba", "opencv", "scikit-image",
                                                 "matplotlib") if v.get(k))
        print(f"rodshear {v['rodshear'] or '(not installed)'}" + (f" (git {rev})" if rev else ""))
        print(libs)
        print(f"{v['platform']}, {v['cpu']} ({v['cpus']} cpus)")
        parser.exit(0)


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rodshear",
        description="Photos of a 2D rod specimen -> DEM direct shear test -> comparison.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    parser.add_argument("--version", action=_Version, help="print the version, the libraries' versions and the "
                                                          "machine, and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip())
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


#: a comma-separated list of numbers that starts with a minus sign ("-0.02,0")
_NEGATIVE_LIST = re.compile(r"-[\d.][\d.eE+-]*(,[\d.eE+-]*)+")


def _join_negative_lists(argv: list[str]) -> list[str]:
    """``--distortion -0.02,0`` -> ``--distortion=-0.02,0``.

    argparse takes a value that starts with "-" for an option unless it is a single
    number, so a list of lens coefficients with a negative first one (barrel distortion,
    the common case) was refused with "expected one argument".
    """
    out: list[str] = []
    for a in argv:
        if out and _NEGATIVE_LIST.fullmatch(a) and out[-1].startswith("--") and "=" not in out[-1]:
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


#: what to do about an operating-system error, by errno (the default: check the path)
OS_ERROR_FIXES: dict[int, str] = {
    errno.ENOSPC: "the disk is full: free some space, or write elsewhere (-o); run the same command "
                  "again to go on",
    errno.EDQUOT: "your disk quota is used up: free some space, or write elsewhere (-o); run the same "
                  "command again to go on",
    errno.EROFS: "that file system is read-only: write elsewhere (-o)",
}

#: what to do after an interruption, per subcommand (the default: run it again)
RESUME_HINTS: dict[str, str] = {
    "run": "run the same command again to go on: finished stages are kept and the shear tests "
           "resume from their last checkpoint",
    "settle": "run the same command again: it goes on from its last checkpoint, where it wrote one (every "
              "~100 s of one core's work)",
    "shear": "add --resume to go on from the last checkpoint",
    "sweep": "run the same command again: finished runs are kept and a stopped one resumes",
    "calibrate": "run the same command again: finished evaluations are kept",
}


class Stopped(KeyboardInterrupt):
    """A termination signal (a batch system's time limit, ``kill``), handled as Ctrl-C is:
    the stages stop, their workers with them, and what is finished stays."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _stop(signum, frame):
    raise Stopped(signum)


def main(argv: list[str] | None = None) -> int:
    parser = _build_parser()
    args = parser.parse_args(_join_negative_lists(sys.argv[1:] if argv is None else list(argv)))
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        previous = signal.signal(signal.SIGTERM, _stop)
    except ValueError:  # not the main thread: leave signals alone
        previous = None
    try:
        return _dispatch(args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _dispatch(args) -> int:
    try:
        return int(args._run(args) or 0)
    except (ImagingError, DEMError, ConfigError) as exc:
        print(f"rodshear {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as exc:
        if exc.filename is None:  # not about a path the user gave: treat as a bug below
            return _internal_error(args, exc)
        # a path that cannot be read or written (permissions, a file where a folder is
        # needed, a full disk): the user's environment, not a bug
        fix = OS_ERROR_FIXES.get(exc.errno, "check the path and its permissions")
        print(f"rodshear {args.command}: error: cannot use {exc.filename}: {exc.strerror or exc}; {fix}",
              file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        what = "stopped by " + signal.Signals(signum).name if signum != signal.SIGINT else "interrupted"
        hint = RESUME_HINTS.get(args.command, "nothing half-written is kept: run it again")
        print(f"rodshear {args.command}: {what}; {hint}", file=sys.stderr)
        return 128 + int(signum)
    except Exception as exc:  # a bug, not bad input: say so in one line unless --debug
        return _internal_error(args, exc)


def _internal_error(args, exc: Exception) -> int:
    if args.debug:
        raise exc
    print(
        f"rodshear {args.command}: internal error: {type(exc).__name__}: {exc} "
        "(re-run with --debug for the traceback and please report it)",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
