"""Pieces shared by the subcommands: config options and progress bars."""

from __future__ import annotations

import contextlib
import sys


def add_config_arguments(parser):
    """``--meta case.toml``, ``--set section.key=value`` (repeatable), ``--quiet``."""
    parser.add_argument("--meta", help="case file (TOML); every key has a default")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a case-file key (repeatable), e.g. --set material.phi_mu_deg=8")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--verbose-json", action="store_true", help="print the full report as JSON")


def add_cluster_arguments(parser, per: str = "run"):
    """``--scheduler ADDRESS``, ``--workers N`` and ``--set`` for the commands that run on Dask."""
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of an existing Dask scheduler (tcp://host:port); default a local cluster")
    parser.add_argument("--workers", type=int, default=None, help="worker processes of the local cluster "
                        "(default: one per core)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help=f"override a case-file key for every {per} (repeatable)")


class _Bar:
    def __init__(self, bar):
        self.bar = bar

    def to(self, value):
        if self.bar is not None:
            self.bar.n = min(float(value), self.bar.total)
            self.bar.refresh()


@contextlib.contextmanager
def progress_bar(desc: str, total: float, unit: str, enabled: bool = True):
    """A tqdm bar on stderr (only on a terminal unless forced), with a ``.to(value)`` method."""
    bar = None
    if enabled and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit=unit, bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} {unit} "
                   "[{elapsed}<{remaining}]", file=sys.stderr)
    try:
        yield _Bar(bar)
    finally:
        if bar is not None:
            bar.close()
