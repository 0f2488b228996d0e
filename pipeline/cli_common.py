"""Pieces shared by the subcommands: config options and progress bars."""

from __future__ import annotations

import contextlib
import sys
import time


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
    """A tqdm bar moved to absolute values. The first value is where the work starts (a
    resumed test reports its checkpoint first): the rate counts from there, or a resumed
    test would seem to have done its first part in no time."""

    def __init__(self, bar):
        self.bar = bar
        self.started = False

    def to(self, value):
        if self.bar is not None:
            self.bar.n = min(float(value), self.bar.total)
            if not self.started:
                self.bar.initial = self.bar.n
                self.started = True
            self.bar.refresh()


class _LineBar:
    """Progress as plain lines, for a log file: one at each tenth of ``total`` reached, and
    one every ``every_s`` seconds while it moves, each with the time spent and an estimate
    of the time left. As in :class:`_Bar`, the first value is where the work starts and the
    estimate counts from there."""

    def __init__(self, desc, total, unit, stream, every_s=60.0, clock=time.monotonic):
        self.desc, self.total, self.unit, self.stream = desc, float(total), unit, stream
        self.every_s, self.clock = every_s, clock
        self.t0 = self.last_t = clock()
        self.value = self.last_value = 0.0
        self.tenths = 0
        self.start = None  # (time, value) of the first report

    def to(self, value):
        value = min(float(value), self.total)
        if self.start is None:
            self.start = (self.clock(), value)
        if value <= self.value:
            return
        self.value = value
        t = self.clock()
        tenths = int(10 * value / self.total) if self.total > 0 else 10
        if tenths > self.tenths or (t - self.last_t >= self.every_s and value > self.last_value):
            self.tenths = max(tenths, self.tenths)
            self.last_t, self.last_value = t, value
            self._line(t)

    def _line(self, t):
        spent = t - self.t0
        frac = self.value / self.total if self.total > 0 else 1.0
        t_start, v_start = self.start
        done = self.value - v_start
        left = (f", ~{(t - t_start) * (self.total - self.value) / done:.0f} s left"
                if 0 < frac < 1 and done > 0 and t > t_start else "")
        print(f"{self.desc}: {100 * frac:.0f}% ({self.value:.3g}/{self.total:.3g} {self.unit}) in {spent:.0f} s{left}",
              file=self.stream, flush=True)


def _terminal_columns() -> int:
    """Width of the terminal stderr is on; 0 where it reports none (a pseudo-terminal made
    without a size, as some containers and CI runners make them: tqdm then draws nothing)."""
    import os

    try:
        return os.get_terminal_size(sys.stderr.fileno()).columns
    except (OSError, ValueError):
        return 0


@contextlib.contextmanager
def progress_bar(desc: str, total: float, unit: str, enabled: bool = True):
    """Progress on stderr, with a ``.to(value)`` method: a tqdm bar on a terminal, plain
    lines (:class:`_LineBar`) where stderr goes to a file or a pipe, as in a batch job, or
    to a terminal of no width."""
    if not enabled:
        yield _Bar(None)
        return
    if not sys.stderr.isatty() or _terminal_columns() == 0:
        yield _LineBar(desc, total, unit, sys.stderr)
        return
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit=unit, bar_format="{l_bar}{bar}| {n:.3g}/{total:.3g} {unit} "
               "[{elapsed}<{remaining}]", file=sys.stderr)
    try:
        yield _Bar(bar)
    finally:
        bar.close()
