"""Runs that survive (issue 7): kill -9 and resume, damaged checkpoints, atomic writes,
bit-for-bit determinism.

The kill test runs `rodshear run` in a subprocess on a tiny generated case with two friction
angles (so the model stages run in worker processes), SIGKILLs it three times -- at a seeded
random moment of settling, at a seeded random record of the shear test past its first
checkpoint, and as tracking starts -- and runs the same command a fourth time to
completion. Its outputs must equal those of an uninterrupted run of the same command byte
for byte, except:

- JSON keys that hold wall-clock times (``wall_time_s``, ``started``, ``seconds``,
  ``wall_s``) and the stage status in ``run.json`` (``ran`` / ``skipped``, which says what
  the resumed run redid), and the output folder's own path;
- the key of the figures stage in ``figures/stage.json``: it hashes the shear stages'
  ``summary.json``, which holds their wall time;
- ``report.html``: it prints the date and time it was written and a table of stage timings.

PNG figures carry no date (pipeline.figures writes fixed metadata), npz archives carry none
(numpy writes zip entries dated 1980-01-01), so both are compared byte for byte.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dem import io as dem_io
from dem.apparatus import Apparatus
from dem.model import paper_law
from dem.settle import build_specimen, reference_overlaps, settle
from dem.shear import CHECKPOINT_FILE, CHECKPOINT_PREV_FILE, RECORD_COLUMNS, ShearTest
from imaging.packing import bidisperse_packing
from pipeline.make_samples import make_case

ROOT = Path(__file__).resolve().parents[1]
X_MAX = 0.003          # 60 records of 5e-5 m: checkpoints after records 20 and 40
RECORD_EVERY = 5e-5
RUN_ARGS = ["--quiet", "--set", "test.rate_m_per_s=0.04"]
#: Keys of run records that hold wall-clock times or what a re-run skipped or redid and why.
VOLATILE_KEYS = {"wall_time_s", "started", "seconds", "wall_s", "status", "reason"}
#: Files that embed the time they were written.
DATED_FILES = {"report.html"}
HAVE_PROC = Path("/proc/self/stat").is_file()


# ---------------------------------------------------------------------------- helpers
def _command(case: Path, out: Path, *pre: str) -> list[str]:
    return [sys.executable, "-m", "pipeline.cli", *pre, "run", str(case), "-o", str(out), *RUN_ARGS]


def _proc_table() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state) of every process (Linux /proc)."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        rest = text[text.rindex(")") + 2:].split()
        table[int(stat.parent.name)] = (int(rest[1]), rest[0])
    return table


def _descendants(pid: int) -> list[int]:
    table = _proc_table()
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, (pp, _) in table.items() if pp == p]
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return text[text.rindex(")") + 2] != "Z"  # a zombie has stopped for good


def _kill_when(proc: subprocess.Popen, ready, timeout: float = 240.0, delay: float = 0.0,
               sig: int = signal.SIGKILL) -> list[int]:
    """Send ``sig`` to ``proc`` (not to its workers) once ``ready()`` holds (plus ``delay``
    s) and wait for it to end; returns its descendants."""
    t_end = time.monotonic() + timeout
    while not ready():
        assert proc.poll() is None, f"the run ended (code {proc.returncode}) before the kill point"
        assert time.monotonic() < t_end, "the kill point was never reached"
        time.sleep(0.003)
    if delay:
        time.sleep(delay)
    kids = _descendants(proc.pid)
    os.kill(proc.pid, sig)
    proc.wait(timeout=60)
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
    return kids


def _assert_no_orphan(kids: list[int]) -> None:
    t_end = time.monotonic() + 10.0
    while any(_alive(k) for k in kids) and time.monotonic() < t_end:
        time.sleep(0.05)
    assert not [k for k in kids if _alive(k)], "a worker outlived the killed run and may still write"


def _stage(out: Path, name: str) -> dict:
    try:
        return json.loads((out / name / "stage.json").read_text())
    except (OSError, ValueError):
        return {}


def _clean(obj, out: Path):
    if isinstance(obj, dict):
        return {k: _clean(v, out) for k, v in obj.items() if k not in VOLATILE_KEYS}
    if isinstance(obj, list):
        return [_clean(v, out) for v in obj]
    if isinstance(obj, str):
        return obj.replace(str(out), "<OUT>")
    return obj


def _assert_same_outputs(ref: Path, other: Path) -> int:
    files = sorted(p.relative_to(ref) for p in ref.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(other) for p in other.rglob("*") if p.is_file())
    compared = 0
    for rel in files:
        if rel.name in DATED_FILES:
            continue
        a, b = (ref / rel).read_bytes(), (other / rel).read_bytes()
        if rel.suffix == ".json":
            ja, jb = _clean(json.loads(a), ref), _clean(json.loads(b), other)
            if rel.parts[0] == "figures":  # its key hashes summary.json, which holds the shear's wall time
                for j in (ja, jb):
                    j.pop("key"), j.pop("input_digests", None)
            assert ja == jb, rel
        else:
            assert a == b, f"{rel} differs"
        compared += 1
    return compared


# ---------------------------------------------------------------------------- kill -9
@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("case")
    make_case(folder, seed=11, px_per_cm=30.0, x_max=X_MAX, height_m=0.03, width_m=0.06, lower_depth_m=0.015,
              photo_x=(0.001,), phis=(16, 8), rate=0.04)
    return folder


@pytest.fixture(scope="module")
def reference(case, tmp_path_factory):
    out = tmp_path_factory.mktemp("uninterrupted")
    proc = subprocess.run(_command(case, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.both_cores  # the run's two friction angles go to two worker processes on two cores
@pytest.mark.skipif(not HAVE_PROC, reason="needs /proc to find the worker processes")
def test_kill_9_then_the_same_command_gives_the_uninterrupted_outputs(case, reference, tmp_path):
    rng = np.random.default_rng(7)
    out = tmp_path / "out"
    shear = out / "shear_phi16"
    n_records = round(X_MAX / RECORD_EVERY)

    # 1. killed at a random moment of settling (the worker processes are running)
    with open(tmp_path / "err1.txt", "w") as err:
        proc = subprocess.Popen(_command(case, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        kids = _kill_when(proc, lambda: (out / "settle_phi16" / "stage.json").is_file(), delay=rng.uniform(0, 0.2))
    assert kids, "the model stages should run in worker processes"
    _assert_no_orphan(kids)
    assert _stage(out, "settle_phi16").get("completed") is False    # the kill landed mid-settling

    # 2. killed at a random record of the shear test, past its first checkpoint
    k_kill = int(rng.integers(22, n_records - 3))
    frame = shear / "frames" / f"frame{k_kill:05d}.npz"
    t_start = time.time()

    def reached():  # written by this run (the first one may have got this far too)
        try:
            return frame.stat().st_mtime >= t_start
        except OSError:
            return False

    with open(tmp_path / "err2.txt", "w") as err:
        proc = subprocess.Popen(_command(case, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        kids = _kill_when(proc, reached)
    _assert_no_orphan(kids)
    assert _stage(out, "shear_phi16").get("completed") is False   # the kill landed mid-shear
    k_ck = dem_io.read_state_file(shear / CHECKPOINT_FILE).metadata["k"]
    assert 20 <= k_ck <= k_kill

    # 3. resumed (logging at INFO), then killed as soon as tracking starts
    with open(tmp_path / "err3.txt", "w") as err:
        proc = subprocess.Popen(_command(case, out, "-v"), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
        kids = _kill_when(proc, lambda: (out / "track" / "stage.json").is_file())
    _assert_no_orphan(kids)
    assert f"resuming at record {k_ck} " in (tmp_path / "err3.txt").read_text()   # resumed, not redone
    assert _stage(out, "shear_phi16").get("completed") is True
    assert _stage(out, "track").get("completed") is not True

    # 4. the same command again, to the end
    proc = subprocess.run(_command(case, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    compared = _assert_same_outputs(reference, out)
    assert compared >= 30
    leftovers = [p for p in out.rglob("*") if ".tmp" in p.name or p.name.startswith("checkpoint") or p.name == "frames"]
    assert not leftovers


@pytest.mark.both_cores  # the run's two friction angles go to two worker processes on two cores
@pytest.mark.skipif(not HAVE_PROC, reason="needs /proc to find the worker processes")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_or_ctrl_c_stops_the_workers_at_once_and_says_how_to_go_on(case, reference, tmp_path, sig):
    """``kill PID`` (or a batch system's time limit) and Ctrl-C mid-shear, sent to the main
    process only: the workers stop with it, before their tests end, and one line says how
    to go on. Until Dec 2026 SIGTERM ended the run with a multiprocessing warning and no
    word, and SIGINT waited for both shear tests to finish."""
    out = tmp_path / "out"
    frame = out / "shear_phi16" / "frames" / "frame00025.npz"
    with open(tmp_path / "err.txt", "w") as err:
        # SIGINT as a terminal delivers it (a background job may have it ignored)
        proc = subprocess.Popen(_command(case, out), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        kids = _kill_when(proc, frame.is_file, sig=sig)
    assert kids, "the model stages should run in worker processes"
    _assert_no_orphan(kids)
    assert proc.returncode == 128 + sig
    assert _stage(out, "shear_phi16").get("completed") is False  # stopped, not waited for
    text = (tmp_path / "err.txt").read_text()
    assert "Traceback" not in text
    # a stage that finished before the signal may have logged its warnings (the 8-degree
    # test's inertial number at 0.04 m/s); apart from those, one line
    lines = [ln for ln in text.strip().splitlines() if not ln.startswith("WARNING: ")]
    what = "interrupted" if sig == signal.SIGINT else "stopped by SIGTERM"
    assert lines == [f"rodshear run: {what}; run the same command again to go on: finished stages are kept "
                     "and the shear tests resume from their last checkpoint"]
    if sig == signal.SIGTERM:  # ... and it does go on, to the uninterrupted outputs
        proc = subprocess.run(_command(case, out), cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
        assert _assert_same_outputs(reference, out) >= 30


# ---------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def small():
    """A settled specimen of ~30 rods in a 5 cm box."""
    app = Apparatus(width=0.05, lower_depth=0.0125, upper_height=0.03)
    pk = bidisperse_packing(width_m=0.05, height_m=0.025, rng=3)
    law = paper_law(16.0)
    return settle(pk.xy_m, pk.r_m, app, law, max_time_s=0.5).state, app, law


SMALL_KW = dict(rate=0.05, x_max=12 * RECORD_EVERY, record_every=RECORD_EVERY, snapshots_at=[], checkpoint_every=4,
                ramp=1e-4)


class _Killed(Exception):
    pass


def _interrupted(state, app, law, folder: Path, after_record: int) -> None:
    def stop(x, x_max):
        if x > (after_record - 0.5) * RECORD_EVERY:
            raise _Killed

    with pytest.raises(_Killed):
        ShearTest(state, app, law, folder, **SMALL_KW).run(progress=stop)


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip(path: Path) -> None:
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    path.write_bytes(bytes(raw))


@pytest.mark.parametrize("damage, resumed_at", [
    ({"latest": _truncate}, 4),
    ({"latest": _flip}, 4),
    ({"latest": _flip, "previous": _truncate}, None),
])
def test_a_damaged_checkpoint_is_refused_and_the_previous_one_used(small, tmp_path, caplog, damage, resumed_at):
    state, app, law = small
    ShearTest(state, app, law, tmp_path / "a", **SMALL_KW).run()
    ref = (tmp_path / "a" / "timeseries.csv").read_bytes()
    b = tmp_path / "b"
    _interrupted(state, app, law, b, after_record=10)      # checkpoints after records 4 and 8
    assert dem_io.read_state_file(b / CHECKPOINT_FILE).metadata["k"] == 8
    assert dem_io.read_state_file(b / CHECKPOINT_PREV_FILE).metadata["k"] == 4
    damage["latest"](b / CHECKPOINT_FILE)
    if "previous" in damage:
        damage["previous"](b / CHECKPOINT_PREV_FILE)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="dem.shear"):
        ShearTest(state, app, law, b, **SMALL_KW).run(resume=True)
    refused = [r.getMessage() for r in caplog.records if "refused checkpoint" in r.getMessage()]
    assert len(refused) == len(damage)
    assert all("\n" not in m and ("checksum" in m or "corrupted" in m) for m in refused)
    resumed = [r.getMessage() for r in caplog.records if r.getMessage().startswith("resuming at record")]
    if resumed_at is None:
        assert not resumed and "the start of the test" in refused[-1]
    else:
        assert resumed and resumed[0].startswith(f"resuming at record {resumed_at} ")
    assert (b / "timeseries.csv").read_bytes() == ref             # the same record, bit for bit
    assert not (b / CHECKPOINT_FILE).exists() and not (b / CHECKPOINT_PREV_FILE).exists()


def test_a_checkpoint_of_another_specimen_is_not_resumed(small, tmp_path):
    state, app, law = small
    _interrupted(state, app, law, tmp_path, after_record=6)
    other = state.copy()
    other.discs.xy = other.discs.xy + 1e-6
    from dem.errors import DEMError

    with pytest.raises(DEMError, match="other settings"):
        ShearTest(other, app, law, tmp_path, **SMALL_KW).run(resume=True)


# ---------------------------------------------------------------------------- atomic writes
class _DiskFull(OSError):
    pass


def _partial_then_fail(path, data: bytes = b"half a file"):
    Path(path).write_bytes(data)
    raise _DiskFull("no space left on device")


def _write_csv_imaging(path):
    from imaging.io import write_csv_atomic

    write_csv_atomic(path, ["a", "b"], [[1, 2.5], [3, None]])


def _write_timeseries(path):
    from dem.shear import write_timeseries

    write_timeseries(path, {c: np.arange(3.0) for c in RECORD_COLUMNS})


def _write_json(path):
    from pipeline.stages import write_json

    write_json(path, {"stage": "x", "completed": True})


def _write_figure(path):
    import matplotlib.figure

    from pipeline.figures import save_figure

    fig = matplotlib.figure.Figure()
    fig.add_subplot().plot([0, 1], [1, 0])
    save_figure(fig, path.with_suffix(""))


def _write_state(path, small_state):
    dem_io.save_state(path, small_state)


def _break_imaging(mp):
    import imaging.io

    real = imaging.io.os.fdopen

    def fdopen(fd, mode="r", *a, **k):
        fh = real(fd, mode, *a, **k)
        fh.write(b"a,b\n1,")
        fh.close()
        raise _DiskFull("no space left on device")

    mp.setattr(imaging.io.os, "fdopen", fdopen)


def _break_savetxt(mp):
    import dem.shear

    mp.setattr(dem.shear.np, "savetxt", lambda fname, *a, **k: _partial_then_fail(fname))


def _break_write_text(mp):
    real = Path.write_text

    def write_text(self, data, *a, **k):
        if ".tmp" in self.name:
            real(self, data[: len(data) // 2], *a, **k)
            raise _DiskFull("no space left on device")
        return real(self, data, *a, **k)

    mp.setattr(Path, "write_text", write_text)


def _break_savefig(mp):
    import matplotlib.figure

    mp.setattr(matplotlib.figure.Figure, "savefig", lambda self, fname, *a, **k: _partial_then_fail(fname))


def _break_fsync(mp):
    import dem.io

    def fsync(fd):
        raise _DiskFull("no space left on device")

    mp.setattr(dem.io.os, "fsync", fsync)


@pytest.mark.parametrize("name, write, break_it", [
    ("tracks.csv", _write_csv_imaging, _break_imaging),
    ("timeseries.csv", _write_timeseries, _break_savetxt),
    ("stage.json", _write_json, _break_write_text),
    ("fig06.png", _write_figure, _break_savefig),
    ("state.npz", _write_state, _break_fsync),
])
def test_a_failure_mid_write_leaves_the_old_file(small, tmp_path, monkeypatch, name, write, break_it):
    path = tmp_path / name
    args = (small[0],) if write is _write_state else ()
    write(path, *args)
    old = path.read_bytes()
    assert len(old) > 10
    with monkeypatch.context() as mp:
        break_it(mp)
        with pytest.raises(_DiskFull):
            write(path, *args)
    assert path.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]    # no temporary left behind


def test_temporaries_of_a_killed_writer_are_removed_when_the_stage_reruns(tmp_path):
    from pipeline.stages import run_stage

    folder = tmp_path / "stage"
    folder.mkdir()
    (folder / ".particles.csv.k2j3h4.tmp").write_text("half")
    (folder / "frames").mkdir()
    (folder / "frames" / ".frame00003.npz.abcd.tmp").write_bytes(b"PK")
    (folder / "keep.csv").write_text("a\n")
    run_stage("s", folder, [], {}, lambda f: None)
    names = sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))
    assert names == ["frames", "keep.csv", "stage.json"]


# ---------------------------------------------------------------------------- determinism
@pytest.fixture(scope="module")
def large():
    """~430 rods (enough for two threads: dem.config.MIN_DISCS_PER_THREAD = 200), placed as
    packed under gravity, with the box halves and the plate, not settled (the test's first
    records are the plate coming down under the surcharge: a busy, chaotic stretch where any
    difference of order would show)."""
    app = Apparatus(width=0.15, lower_depth=0.035, upper_height=0.06)
    pk = bidisperse_packing(width_m=0.15, height_m=0.07, diameters_m=(0.005,), mass_ratio=(1,), rng=9)
    law = paper_law(16.0)
    state, _ = build_specimen(pk.xy_m, pk.r_m, app, surcharge_Pa=49e3)
    return reference_overlaps(state, law), app, law


@pytest.mark.parametrize("threads", [1, pytest.param(2, marks=[pytest.mark.both_cores, pytest.mark.skipif(
    __import__("numba").config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads (a machine with 2 cores)")])])
def test_same_inputs_seed_and_threads_give_the_same_numbers(large, tmp_path, threads):
    state, app, law = large
    assert state.discs.n >= 400
    # two records (the second after a checkpoint restart), ~7500 steps: short, because two
    # threads meet at a barrier every step and crawl on a loaded machine
    kw = dict(rate=0.2, x_max=2 * RECORD_EVERY, record_every=RECORD_EVERY, snapshots_at=[], ramp=RECORD_EVERY,
              threads=threads, checkpoint_every=1)
    runs = []
    for k in range(2):
        test = ShearTest(state, app, law, tmp_path / f"run{k}", **kw)
        res = test.run()
        assert test.sim.threads == threads
        runs.append(res)
    a, b = runs
    for c in RECORD_COLUMNS:
        assert np.array_equal(a.record[c], b.record[c], equal_nan=True), c
    assert np.array_equal(a.state.discs.xy, b.state.discs.xy)
    assert np.array_equal(a.state.discs.omega, b.state.discs.omega)
    assert (tmp_path / "run0" / "timeseries.csv").read_bytes() == (tmp_path / "run1" / "timeseries.csv").read_bytes()
    # the runs did something: the plate came down and the rods moved
    assert np.abs(a.record["y_m"]).max() > 1e-7
    assert np.abs(a.state.discs.xy - state.discs.xy).max() > 1e-7


def test_checkpoints_of_another_run_are_dropped_before_the_shear_stage(tmp_path):
    from pipeline.run_case import _drop_foreign_checkpoints
    from pipeline.stages import STAGE_FILE, stage_key

    inp = tmp_path / "state.npz"
    inp.write_bytes(b"settled")
    folder = tmp_path / "shear_phi16"
    folder.mkdir()
    settings = {"test": {"x_max_m": 0.01}}

    def interrupted_stage():
        (folder / STAGE_FILE).write_text(json.dumps({"key": stage_key([inp], settings), "completed": False}))
        for name in (CHECKPOINT_FILE, CHECKPOINT_PREV_FILE):
            (folder / name).write_bytes(b"PK")

    interrupted_stage()
    _drop_foreign_checkpoints(folder, [inp], settings, force=False)
    assert (folder / CHECKPOINT_FILE).exists() and (folder / CHECKPOINT_PREV_FILE).exists()   # same stage: resume
    for change in ("settings", "input", "force"):
        interrupted_stage()
        new_settings = {"test": {"x_max_m": 0.02}} if change == "settings" else settings
        if change == "input":
            inp.write_bytes(b"settled again")
        _drop_foreign_checkpoints(folder, [inp], new_settings, force=change == "force")
        assert not (folder / CHECKPOINT_FILE).exists() and not (folder / CHECKPOINT_PREV_FILE).exists(), change


# ---------------------------------------------------------------------------- two runs, one folder
#: A second process that holds a folder as a run of ours does, until it is killed.
_HOLDER = ("import sys, time\n"
           "from dem.io import hold_folder\n"
           "with hold_folder(sys.argv[1]):\n"
           "    print('held', flush=True)\n"
           "    time.sleep(300)\n")


@contextlib.contextmanager
def _held_by_another_process(folder: Path):
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(folder)], cwd=ROOT, stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        yield proc
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


def test_a_shear_test_into_a_folder_another_run_writes_is_refused_until_that_run_dies(small, tmp_path):
    from dem.errors import DEMError

    state, app, law = small
    folder = tmp_path / "shear"
    with _held_by_another_process(folder) as holder:
        with pytest.raises(DEMError, match="being written by another rodshear process") as err:
            ShearTest(state, app, law, folder, **SMALL_KW).run()
        assert "\n" not in str(err.value) and "another folder" in str(err.value)
        assert [p.name for p in folder.iterdir()] == [dem_io.LOCK_FILE]     # nothing of the refused run
        holder.kill()           # kill -9: the lock goes with the process
        holder.wait()
        ShearTest(state, app, law, folder, **SMALL_KW).run()
    assert (folder / "timeseries.csv").is_file()


def _another_process_tries(folder: Path) -> str:
    """What another process gets that tries to hold ``folder``: 'held' or its error."""
    code = ("import sys\nfrom dem.errors import DEMError\nfrom dem.io import hold_folder\n"
            "try:\n    with hold_folder(sys.argv[1]):\n        print('held')\n"
            "except DEMError as exc:\n    print(exc)\n")
    return subprocess.run([sys.executable, "-c", code, str(folder)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60, check=True).stdout.strip()


def test_holding_a_folder_is_reentrant_in_a_process_and_released_after(tmp_path):
    folder = tmp_path / "out"
    with dem_io.hold_folder(folder):
        with dem_io.hold_folder(folder / "."):      # the same folder by another name
            assert "being written by another rodshear process" in _another_process_tries(folder)
        assert "being written by another rodshear process" in _another_process_tries(folder)  # still held
    assert _another_process_tries(folder) == "held"                 # released
    assert (folder / dem_io.LOCK_FILE).read_bytes() == b""   # empty, so outputs stay byte-identical


def test_rodshear_run_into_a_folder_another_run_writes_exits_2_and_touches_nothing(tmp_path, capsys):
    from pipeline.cli import main

    out = tmp_path / "out"
    with _held_by_another_process(out):
        code = main(["run", str(ROOT / "sample_images" / "case1"), "-o", str(out), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and err.startswith("rodshear run: error: ")
    assert "being written by another rodshear process" in err and "-o" in err
    assert [p.name for p in out.iterdir()] == [dem_io.LOCK_FILE]


def test_export_lammps_holds_its_folder_and_a_refused_export_leaves_none(small, tmp_path, capsys):
    """export-lammps writes a deck and, with --run, LAMMPS's record into its folder: a second
    export into a folder another rodshear process writes is refused, touching nothing; an
    export refused by the deck's own checks leaves no folder behind."""
    from pipeline.cli import main

    state, app, law = small
    meta = {"apparatus": {f: getattr(app, f) for f in app.__dataclass_fields__}}
    settled = tmp_path / "settled"
    settled.mkdir()
    dem_io.save_state(settled / "state.npz", state, law=law, metadata=meta)
    out = tmp_path / "deck"  # the settled rods keep reference overlaps, which the deck shrinks
    with _held_by_another_process(out):
        code = main(["export-lammps", str(settled), "-o", str(out), "--quiet", "--reference-overlaps", "shrink"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.count("\n") == 0 and "being written by another rodshear process" in err
        assert [p.name for p in out.iterdir()] == [dem_io.LOCK_FILE]
    # the holder is gone
    assert main(["export-lammps", str(settled), "-o", str(out), "--quiet", "--reference-overlaps", "shrink"]) == 0
    assert (out / "in.shear").is_file()
    capsys.readouterr()
    refused = tmp_path / "refused"  # the default, --reference-overlaps error, refuses them
    code = main(["export-lammps", str(settled), "-o", str(refused), "--quiet"])
    assert code == 2 and "reference overlaps" in capsys.readouterr().err
    assert not refused.exists()
