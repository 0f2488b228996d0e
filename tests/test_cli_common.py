"""The command line's shared pieces: progress where stderr is a log file, and option values
that start with a minus sign."""

from __future__ import annotations

import io

import pytest

from pipeline.cli import _build_parser, _join_negative_lists
from pipeline.cli_common import _Bar, _LineBar, progress_bar


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_in_a_log_file_is_a_line_per_tenth_and_per_minute():
    out, clock = io.StringIO(), _Clock()
    bar = _LineBar("shear phi16", 1.0, "cm", out, every_s=60.0, clock=clock)
    for t, x in [(0, 0.0), (1, 0.05), (2, 0.08), (4, 0.2), (5, 0.21), (70, 0.22), (71, 0.23), (90, 0.23), (200, 0.23),
                 (300, 1.0), (301, 1.0)]:
        clock.t = t
        bar.to(x)
    lines = out.getvalue().splitlines()
    assert lines == [
        "shear phi16: 20% (0.2/1 cm) in 4 s, ~16 s left",   # the first tenths crossed
        "shear phi16: 22% (0.22/1 cm) in 70 s, ~248 s left",  # a minute since the last line
        "shear phi16: 100% (1/1 cm) in 300 s",
    ]


def test_a_resumed_run_estimates_the_time_left_from_where_it_started():
    """A resumed shear test reports its checkpoint first (here 0.6 of 1 cm): the first 0.6
    was not done in no time, so the estimate counts from there."""
    out, clock = io.StringIO(), _Clock()
    bar = _LineBar("shear phi16", 1.0, "cm", out, every_s=60.0, clock=clock)
    for t, x in [(0, 0.6), (10, 0.7), (20, 0.8)]:
        clock.t = t
        bar.to(x)
    assert out.getvalue().splitlines() == [
        "shear phi16: 60% (0.6/1 cm) in 0 s",
        "shear phi16: 70% (0.7/1 cm) in 10 s, ~30 s left",
        "shear phi16: 80% (0.8/1 cm) in 20 s, ~20 s left",
    ]


def test_a_terminal_bar_counts_its_rate_from_the_first_value():
    from tqdm import tqdm

    with tqdm(total=1.0, file=io.StringIO()) as t:
        bar = _Bar(t)
        bar.to(0.6)
        bar.to(0.7)
        assert t.format_dict["initial"] == 0.6 and t.n == 0.7


def test_progress_bar_writes_lines_where_stderr_is_not_a_terminal(capsys):
    with progress_bar("settle phi16", 1.0, "of max time") as bar:
        bar.to(0.0)
        bar.to(0.5)
    assert capsys.readouterr().err == "settle phi16: 50% (0.5/1 of max time) in 0 s, ~0 s left\n"
    with progress_bar("settle phi16", 1.0, "of max time", enabled=False) as bar:  # --quiet
        bar.to(0.5)
    assert capsys.readouterr().err == ""


def test_a_terminal_of_no_width_gets_lines(capsys, monkeypatch):
    """A pseudo-terminal made without a size (some containers and CI runners): tqdm draws
    nothing there, so progress comes as lines."""
    import sys

    import pipeline.cli_common as cc

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    monkeypatch.setattr(cc, "_terminal_columns", lambda: 0)
    with progress_bar("shear phi16", 1.0, "cm") as bar:
        bar.to(0.0)
        bar.to(0.5)
    assert capsys.readouterr().err.startswith("shear phi16: 50% (0.5/1 cm) in 0 s")
    monkeypatch.setattr(cc, "_terminal_columns", lambda: 80)
    with progress_bar("shear phi16", 1.0, "cm") as bar:
        assert isinstance(bar, cc._Bar)


def test_a_negative_first_lens_coefficient_is_a_value_not_an_option():
    argv = ["detect", "p.png", "-o", "p.csv", "--distortion", "-0.02,0", "--roi", "1,2,3,4"]
    with pytest.raises(SystemExit):  # what argparse alone makes of it: "expected one argument"
        _build_parser().parse_args(argv)
    args = _build_parser().parse_args(_join_negative_lists(argv))
    assert args.distortion == [-0.02, 0.0] and args.roi == [1.0, 2.0, 3.0, 4.0]
    # a single negative number, "--opt=value" and a following option are left as they are
    assert _join_negative_lists(["--distortion", "-0.02", "-o", "x"]) == ["--distortion", "-0.02", "-o", "x"]
    assert _join_negative_lists(["--distortion=-1,0"]) == ["--distortion=-1,0"]


def test_version_names_the_toolkit_its_libraries_and_the_machine(capsys):
    """``rodshear --version``: what a methods section cites, each checked against its source."""
    import subprocess
    from importlib.metadata import version
    from pathlib import Path

    import cv2
    import numba
    import numpy as np
    import skimage

    from pipeline.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    first, libs, machine = capsys.readouterr().out.splitlines()
    assert first.startswith(f"rodshear {version('rodshear')}")
    root = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True)
    if head.returncode == 0:  # a checkout: its revision is named
        assert f"(git {head.stdout.strip()}" in first
    parts = dict(p.rsplit(" ", 1) for p in libs.split(", "))
    assert parts["numpy"] == np.__version__ and parts["numba"] == numba.__version__
    assert parts["scikit-image"] == skimage.__version__
    assert parts["opencv"].startswith(cv2.__version__)
    with open("/proc/cpuinfo") if Path("/proc/cpuinfo").is_file() else io.StringIO("") as fh:
        names = {ln.split(":", 1)[1].strip() for ln in fh if ln.lower().startswith("model name")}
    if names:
        assert any(n in machine for n in names)
