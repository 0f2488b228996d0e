"""Parameter sweeps of the model stages as Dask tasks (``rodshear sweep``).

Every combination of the varied keys runs the model stages (settling, shearing, and the
comparison with the tracked photos when the case has photos during shearing) of every case
folder. Each stage is a Dask task built on :func:`pipeline.stages.run_stage`, so a re-run
reuses finished stages and a killed shear resumes from its checkpoint.

Layout under ``OUT``::

    shared/<case>/detect/<group>/    particles.csv (once per case and detection group)
    shared/<case>/track/<group>/     tracks_xNNN.csv (cases with photos during shearing)
    shared/<case>/settle/<group>/    state.npz (once per case and settling group)
    runs/<case>/<run id>/shear/      timeseries.csv, summary.json, snapshots/
    runs/<case>/<run id>/compare/    metrics.csv (cases with photos)
    sweep.csv, sweep.json, sweep_peak.png, sweep_peak.pdf

A run id is ``key=value,key=value`` over the varied keys (``default`` when nothing
varies); a group is the same over the varied keys the stage depends on (``common`` when
none does).

Which stages a key affects (the sharing rule): a stage is shared by every run whose values
of the keys that stage *reads* agree. Detection reads :data:`pipeline.case.DETECT_KEYS`,
tracking :data:`~pipeline.case.TRACK_KEYS`, settling :data:`~pipeline.case.SETTLE_KEYS`; tracking and
settling also depend on everything detection reads (their input is detection's output). So varying only ``test.rate_m_per_s`` settles once per case;
varying ``material.phi_mu_deg`` settles once per value, because the specimen settles with
that friction; varying an ``imaging`` key that detection reads detects, tracks and settles
once per value, ``imaging.correct_camera_motion`` only tracks once per value.
``run.seed`` counts for settling (conservatively: no model stage draws random numbers
today, so runs that differ only in the seed give identical numbers). Where a case file lists
several friction angles and the sweep does not vary ``material.phi_mu_deg``, the first
(the main angle of ``rodshear run``) is used.

Every task runs with ``run.threads = 1`` (``--set run.threads`` is ignored and the key
cannot be varied); the default cluster is a
``distributed.LocalCluster`` of one single-threaded worker process per core whose
environment sets ``NUMBA_NUM_THREADS=1``, so tasks do not oversubscribe the cores. With
``scheduler="tcp://host:port"`` the tasks go to an existing cluster, whose workers must see
the case and output folders under the same paths (a shared file system).

A task that fails (bad settling, an unstable time step, a dead worker) gives its run the
status ``failed`` and a one-line ``error`` in ``sweep.csv``; the other runs go on.
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import itertools
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from pipeline.case import DETECT_KEYS, SCHEMA, SETTLE_KEYS, TRACK_KEYS, parse_override, stage_settings, track_settings
from pipeline.errors import ConfigError
from pipeline.stages import hold_folder, output_folder

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------
# Rules (one place)
# --------------------------------------------------------------------------------------
#: Short names accepted for varied keys.
ALIASES = {"seed": "run.seed"}
#: Keys that cannot be varied: the photo list is the case itself; threads and processes are
#: fixed by the sweep (one numba thread per Dask task).
NOT_VARIABLE = ("photos.before", "photos.during", "run.threads", "run.processes")
#: Numba threads of every task.
TASK_THREADS = 1
#: Seconds to wait for an existing scheduler before giving up.
CONNECT_TIMEOUT_S = 15
#: Exit code of ``rodshear sweep`` / ``calibrate`` when a run failed (2 is bad input).
EXIT_RUN_FAILED = 1

SUMMARY_COLUMNS = ("peak_ratio_apparent", "residual_ratio_apparent", "peak_ratio_true", "max_dilatancy_rate")
METRIC_NAMES = ("rmse_m", "mean_angle_deg", "correlation", "rotation_sign_agreement", "rotation_rmse_deg")
TAIL_COLUMNS = ("runtime_s", "status", "error")
#: Columns left out when two sweeps are compared for identical results (timings).
TIMING_COLUMNS = ("runtime_s",)


# --------------------------------------------------------------------------------------
# Parsing and planning
# --------------------------------------------------------------------------------------
def _all_keys() -> list[str]:
    return [f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys]


def canonical_key(name: str, option: str = "--vary") -> str:
    """The ``section.key`` of a varied key (``seed`` -> ``run.seed``); ConfigError if unknown."""
    key = ALIASES.get(name.strip(), name.strip())
    if key not in _all_keys():
        match = difflib.get_close_matches(key, _all_keys() + list(ALIASES), n=1, cutoff=0.5)
        hint = f"; did you mean '{match[0]}'?" if match else "; see `rodshear run --help` for the keys"
        raise ConfigError(f"{option}: unknown key '{name}'{hint}")
    if key in NOT_VARIABLE:
        raise ConfigError(f"{option}: '{key}' cannot be varied in a sweep (the sweep fixes it); vary another key")
    return key


def parse_vary(text: str) -> tuple[str, list]:
    """Parse ``section.key=v1,v2,...`` (each value in TOML syntax) into ``(name, values)``.

    The name is kept as written (``seed`` stays ``seed``); duplicates are dropped.

    Raises
    ------
    ConfigError
        No ``=``, an unknown key (with the nearest valid one) or no value.
    """
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ConfigError(f"--vary expects section.key=v1,v2,... (e.g. material.phi_mu_deg=8,12,16), got {text!r}")
    canonical_key(name)
    items = [v.strip() for v in raw.split(",")]
    if not any(items):
        raise ConfigError(f"--vary {name}= gives no values; list them, e.g. {name}=8,12,16")
    if not all(items):
        raise ConfigError(f"--vary {text!r} has an empty value; separate the values by single commas")
    values: list = []
    for item in items:
        _, _, value = parse_override(f"x.y={item}")
        if value not in values:
            values.append(value)
    return name, values


def format_value(value) -> str:
    """A value as it appears in run ids and ``sweep.csv``: 8.0 -> ``8``, 12.5 -> ``12.5``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return str(int(value)) if value.is_integer() and abs(value) < 1e15 else repr(value)
    if value is None:
        return "none"
    return str(value)


def run_id(items: Sequence[tuple[str, Any]], empty: str = "default") -> str:
    """``key=value,key=value`` of a run's varied values (folder name)."""
    return ",".join(f"{k}={format_value(v)}" for k, v in items) or empty


def _safe_name(text: str) -> str:
    bad = set('/\\:*?"<>|') | {"\0"}
    return "".join("_" if c in bad else c for c in text)


@dataclass
class RunSpec:
    """One run of a sweep: a case and the varied values, with its folders and config."""

    case: str
    case_dir: Path
    values: dict                      # name as given -> value
    cfg: dict
    detect_dir: Path
    track_dir: Path | None
    settle_dir: Path
    run_dir: Path

    @property
    def id(self) -> str:
        return run_id(list(self.values.items()))


def _overrides_mapping(overrides) -> dict:
    if not overrides:
        return {}
    if isinstance(overrides, Mapping):
        return {str(k): v for k, v in overrides.items()}
    out = {}
    for text in overrides:
        section, key, value = parse_override(text)
        out[f"{section}.{key}"] = value
    return out


def _case_names(case_dirs: Sequence[Path]) -> list[str]:
    names, seen = [], {}
    for c in case_dirs:
        base = _safe_name(Path(c).resolve().name) or "case"
        seen[base] = seen.get(base, 0) + 1
        names.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return names


def plan_sweep(case_dirs: Iterable, vary: Mapping[str, Sequence], out_dir, overrides=None) -> list[RunSpec]:
    """Every run of a sweep, with its configuration checked (nothing runs).

    Parameters
    ----------
    case_dirs : iterable of path
        Case folders (``case.toml`` and photos).
    vary : mapping of str to list
        Varied key (``section.key`` or ``seed``) -> values, in the order to run them.
    out_dir : path
        The sweep's output folder.
    overrides : list of str or mapping, optional
        ``section.key=value`` applied to every run before the varied values.

    Raises
    ------
    ConfigError
        Unknown key, a value of the wrong type or out of range, a key given twice.
    """
    names = list(vary)
    for n in names:
        if not list(vary[n]):
            raise ConfigError(f"--vary {n}= gives no values; list them, e.g. {n}=8,12,16")
    # each value once (a repeated value would make two runs of one folder)
    values = [[v for k, v in enumerate(vary[n]) if v not in list(vary[n])[:k]] for n in names]
    combos = list(itertools.product(*values))
    return plan_points(case_dirs, names, combos, out_dir, overrides)


def plan_points(case_dirs: Iterable, names: Sequence[str], combos: Sequence[Sequence], out_dir, overrides=None,
                compare: bool = True, option: str = "--vary") -> list[RunSpec]:
    """The runs of explicit combinations ``combos`` (tuples of values of ``names``) on each
    case; ``compare=False`` leaves out tracking and comparison. See :func:`plan_sweep`."""
    from pipeline.run_case import load_case

    case_dirs = [Path(c) for c in case_dirs]
    if not case_dirs:
        raise ConfigError(f"no case folder given: give CASE_DIR and {option} section.key=...")
    out = output_folder(out_dir)
    names = list(names)
    keys = [canonical_key(n, option) for n in names]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"{option}: '{dup}' is given twice; give all its values in one {option}")
    base = _overrides_mapping(overrides)
    base.pop("run.threads", None)  # every task runs single-threaded (module docstring)
    runs = []
    for case_dir, case_name in zip(case_dirs, _case_names(case_dirs)):
        for combo in combos:
            values = dict(zip(names, combo))
            ov = {**base, **{k: v for k, v in zip(keys, combo)}, "run.threads": TASK_THREADS}
            try:
                cfg, case = load_case(case_dir, ov)
            except ConfigError as exc:
                raise ConfigError(f"{case_name} {run_id(list(values.items()))}: {exc}") from None
            if isinstance(cfg["material"]["phi_mu_deg"], list):
                cfg["material"]["phi_mu_deg"] = float(cfg["material"]["phi_mu_deg"][0])

            def group(stage_keys, extra=()):
                sel = [(n, v) for n, k, v in zip(names, keys, combo) if k in stage_keys or k in extra]
                return _safe_name(run_id(sel, empty="common"))

            shared = out / "shared" / case_name
            has_photos = compare and bool(cfg["photos"]["during"])
            runs.append(RunSpec(
                case=case_name, case_dir=case, values=values, cfg=cfg,
                detect_dir=shared / "detect" / group(DETECT_KEYS),
                track_dir=shared / "track" / group(TRACK_KEYS, DETECT_KEYS) if has_photos else None,
                settle_dir=shared / "settle" / group(SETTLE_KEYS, DETECT_KEYS),
                run_dir=out / "runs" / case_name / _safe_name(run_id(list(values.items()))),
            ))
    return runs


# --------------------------------------------------------------------------------------
# Tasks (module-level functions of plain data, run in the Dask workers)
# --------------------------------------------------------------------------------------
def one_line(exc: BaseException) -> str:
    """``Type: first line of the message`` of an exception."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".strip()


def _failed(error: str, stage: str) -> dict:
    return {"ok": False, "error": error, "stage": stage}


def _stage_info(st) -> dict:
    return {"name": st.name, "status": st.status, "wall_time_s": float(st.wall_time_s), "reason": st.reason}


def task_detect(case_dir: str, cfg: dict, folder: str) -> dict:
    """Detection of a case's photo before shearing (a shared stage)."""
    os.environ.setdefault("NUMBA_NUM_THREADS", str(TASK_THREADS))
    try:
        from imaging.io import read_image
        from pipeline.run_case import _detect, check_photo_sizes
        from pipeline.stages import run_stage

        case = Path(case_dir)
        photo = case / cfg["photos"]["before"]
        check_photo_sizes(photo, [case / p["file"] for p in cfg["photos"]["during"]])
        st = run_stage("detect", Path(folder), [photo], stage_settings(cfg, DETECT_KEYS),
                       lambda f: _detect(read_image(photo, mirror=cfg["imaging"]["mirror"]), cfg, f),
                       outputs=["particles.csv"])
        return {"ok": True, "particles": str(Path(folder) / "particles.csv"), "stages": [_stage_info(st)]}
    except Exception as exc:  # reported in the run's row, the other runs go on
        return _failed(one_line(exc), "detect")


def task_track(case_dir: str, cfg: dict, detect: dict, folder: str) -> dict:
    """Tracking of a case's photos during shearing (a shared stage)."""
    if not detect["ok"]:
        return detect
    try:
        from pipeline.run_case import _track, photo_tag
        from pipeline.stages import run_stage

        case = Path(case_dir)
        photo = case / cfg["photos"]["before"]
        during = sorted(cfg["photos"]["during"], key=lambda p: p["x_m"])
        files = [case / p["file"] for p in during]
        particles = Path(detect["particles"])
        st = run_stage("track", Path(folder), [photo, particles] + files, track_settings(cfg, particles),
                       lambda f: _track(photo, files, during, particles, cfg, f),
                       outputs=[f"tracks_{photo_tag(p['x_m'])}.csv" for p in during])
        return {"ok": True, "folder": folder, "stages": [_stage_info(st)]}
    except Exception as exc:
        return _failed(one_line(exc), "track")


def task_settle(cfg: dict, detect: dict, folder: str) -> dict:
    """Settling of a case's rods with one set of the settling keys (a shared stage)."""
    if not detect["ok"]:
        return detect
    os.environ.setdefault("NUMBA_NUM_THREADS", str(TASK_THREADS))
    try:
        from pipeline.model_stages import run_settle
        from pipeline.run_case import _small
        from pipeline.stages import run_stage

        particles = Path(detect["particles"])
        st = run_stage("settle", Path(folder), [particles], stage_settings(cfg, SETTLE_KEYS),
                       lambda f: _small(run_settle(particles, f, cfg)), outputs=["state.npz"])
        return {"ok": True, "folder": folder, "stages": [_stage_info(st)]}
    except Exception as exc:
        return _failed(one_line(exc), "settle")


def task_run(cfg: dict, settle: dict, track: dict | None, run_dir: str) -> dict:
    """Shear (and compare) of one run; returns its summary values and stage records."""
    if not settle["ok"]:
        return settle
    if track is not None and not track["ok"]:
        return track
    os.environ.setdefault("NUMBA_NUM_THREADS", str(TASK_THREADS))
    stages = list(settle.get("stages", []))
    try:
        from pipeline.run_case import _shear_config, photos_reached, shear_stage

        settle_dir = Path(settle["folder"])
        out = Path(run_dir)
        sc = _shear_config(cfg)
        st = shear_stage("shear", settle_dir, out / "shear", sc,
                         {"seed": cfg["run"]["seed"], "threads": cfg["run"]["threads"]})
        stages.append(_stage_info(st))
        summary = st.value or json.loads((out / "shear" / "summary.json").read_text())
        result = {"ok": True, "summary": {k: summary.get(k) for k in SUMMARY_COLUMNS}, "metrics": {}}
        during = photos_reached(cfg["photos"]["during"], sc["test"]["x_max_m"])
        if track is not None and during:
            cst = _compare_stage(settle_dir, out / "shear", Path(track["folder"]), during, out / "compare")
            stages.append(_stage_info(cst))
            result["metrics"] = _metric_columns(cst.value["rows"])
        result["stages"] = stages
        return result
    except Exception as exc:
        return {**_failed(one_line(exc), "shear"), "stages": stages}


def _compare_stage(settle_dir: Path, shear_dir: Path, track_dir: Path, during: list, folder: Path):
    """The comparison of a run's snapshots with the tracked photos, as a cached stage."""
    from pipeline.run_case import compare_snapshots, photo_tag
    from pipeline.stages import run_stage

    during = sorted(during, key=lambda p: p["x_m"])
    inputs = [track_dir / f"tracks_{photo_tag(p['x_m'])}.csv" for p in during]
    inputs += [shear_dir / "timeseries.csv", settle_dir / "state.npz"]

    def do(folder: Path):
        rows = compare_snapshots(settle_dir, shear_dir, track_dir, during, folder)["rows"]
        return {"rows": [{k: (float(v) if isinstance(v, (int, float)) else v) for k, v in r.items()} for r in rows]}

    return run_stage("compare", folder, inputs, {"photos": during}, do, outputs=["metrics.csv"])


def _metric_columns(rows: list[dict]) -> dict:
    """``<metric>_xNNN`` of the whole field (region ``all``) of each photo."""
    from pipeline.run_case import photo_tag

    out = {}
    for r in rows:
        if r["region"] != "all":
            continue
        for m in METRIC_NAMES:
            out[f"{m}_{photo_tag(r['x_m'])}"] = r[m]
    return out


# --------------------------------------------------------------------------------------
# The cluster
# --------------------------------------------------------------------------------------
def _require_dask():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ConfigError("Dask is not installed: install rodshear[cluster] (pip install 'rodshear[cluster]')") from None


@contextlib.contextmanager
def dask_client(scheduler=None, workers: int | None = None):
    """A ``distributed.Client``: the one given, one connected to ``scheduler`` (an address),
    or one on a new LocalCluster of ``workers`` single-threaded processes (default: one per
    core), closed on exit.

    Raises
    ------
    ConfigError
        Dask missing, or the scheduler cannot be reached.
    """
    _require_dask()
    import distributed

    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    if scheduler:
        try:
            client = distributed.Client(str(scheduler), timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler} ({one_line(exc)}); "
                              "start one with `dask scheduler` or leave out --scheduler") from None
        try:
            yield client
        finally:
            client.close()
        return
    cluster = local_cluster(workers)
    try:
        client = distributed.Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def local_cluster(workers: int | None = None):
    """A ``distributed.LocalCluster`` for the model stages: ``workers`` processes (default one
    per core) of one thread each, ``NUMBA_NUM_THREADS=1`` in their environment, no dashboard
    and the scheduler's HTTP server on a free port (two clusters on one machine do not clash).
    """
    _require_dask()
    import distributed

    n = int(workers) if workers else (os.cpu_count() or 1)
    if n < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    return distributed.LocalCluster(n_workers=n, threads_per_worker=TASK_THREADS, processes=True,
                                    dashboard_address=None,
                                    scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"},
                                    env={"NUMBA_NUM_THREADS": str(TASK_THREADS)}, silence_logs=logging.ERROR)


def submit_runs(client, runs: Sequence[RunSpec]) -> list:
    """Submit the stages of ``runs`` (shared stages once) and return one future per run."""
    shared: dict = {}

    def once(key, fn, *args):
        if key not in shared:
            shared[key] = client.submit(fn, *args, key=key, pure=False)
        return shared[key]

    futures = []
    for r in runs:
        case = str(r.case_dir)
        det = once(f"detect-{r.detect_dir}", task_detect, case, r.cfg, str(r.detect_dir))
        trk = once(f"track-{r.track_dir}", task_track, case, r.cfg, det, str(r.track_dir)) if r.track_dir else None
        stl = once(f"settle-{r.settle_dir}", task_settle, r.cfg, det, str(r.settle_dir))
        futures.append(client.submit(task_run, r.cfg, stl, trk, str(r.run_dir), key=f"run-{r.run_dir}", pure=False))
    return futures


def gather_runs(client, runs: Sequence[RunSpec], progress: Callable | None = None) -> list[dict]:
    """Run ``runs`` on ``client``; one result dict per run, in the order of ``runs``.

    ``progress(done, total, spec, result)`` is called as each run finishes.
    """
    from distributed import as_completed

    futures = submit_runs(client, runs)
    index = {f.key: k for k, f in enumerate(futures)}
    results: list = [None] * len(runs)
    for done, fut in enumerate(as_completed(futures), start=1):
        k = index[fut.key]
        try:
            res = fut.result()
        except Exception as exc:  # a dead worker or a cancelled task: the run failed
            res = _failed(one_line(exc), "task")
        results[k] = res
        if not res["ok"]:
            log.info("run failed: %s %s: %s", runs[k].case, runs[k].id, res["error"])
        if progress is not None:
            progress(done, len(runs), runs[k], res)
    return results


# --------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------
def run_sweep(case_dirs, vary: Mapping[str, Sequence], out_dir, scheduler=None, workers: int | None = None,
              progress: Callable | None = None, overrides=None) -> dict:
    """Run the model stages for every combination of ``vary`` on every case, as Dask tasks.

    Parameters
    ----------
    case_dirs : iterable of path
        Case folders.
    vary : mapping of str to list
        Varied key (any ``section.key`` of :data:`pipeline.case.SCHEMA`, or ``seed``) -> its
        values; every combination runs.
    out_dir : path
        Output folder (layout in the module docstring).
    scheduler : str or distributed.Client, optional
        An existing cluster (``tcp://host:port``) or client; default a new LocalCluster.
    workers : int, optional
        Worker processes of the LocalCluster (default: one per core).
    progress : callable, optional
        ``progress(done, total, spec, result)`` after each run.
    overrides : list of str or mapping, optional
        ``section.key=value`` applied to every run (``--set``).

    Returns
    -------
    dict
        ``rows`` (the rows of ``sweep.csv`` as dicts), ``columns``, ``failed`` (count),
        ``runs`` (per run: case, values, folder, stage statuses), ``wall_time_s`` and the
        paths of ``csv``, ``json`` and ``figure`` files.

    Raises
    ------
    ConfigError
        Bad keys or values (nothing runs), Dask missing, scheduler unreachable.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    runs = plan_sweep(case_dirs, vary, out, overrides)
    _require_dask()
    with hold_folder(out):  # a second sweep into the same folder is refused
        with dask_client(scheduler, workers) as client:
            results = gather_runs(client, runs, progress)
        return _sweep_outputs(out, runs, results, vary, t0)


def _sweep_outputs(out: Path, runs: Sequence[RunSpec], results: Sequence[dict], vary: Mapping[str, Sequence],
                   t0: float) -> dict:
    """Write ``sweep.csv``, its figure and ``sweep.json``; returns :func:`run_sweep`'s result."""
    names = list(vary)
    columns, rows = sweep_table(runs, results, names)
    csv_path = write_rows(out / "sweep.csv", columns, rows)
    fig_paths = []
    try:
        fig_paths = write_sweep_figure(out / "sweep_peak", rows, names)
    except Exception as exc:  # the numbers are the result; a figure problem must not lose them
        log.warning("sweep figure not written: %s", one_line(exc))
    info = {
        "runs": [{"case": r.case, "values": {k: format_value(v) for k, v in r.values.items()},
                  "folder": str(r.run_dir), "ok": res["ok"], "error": res.get("error", ""),
                  "stages": res.get("stages", [])} for r, res in zip(runs, results)],
        "vary": {n: [format_value(v) for v in vary[n]] for n in names},
        "cases": sorted({str(r.case_dir) for r in runs}),
        "failed": sum(not res["ok"] for res in results),
        "wall_time_s": time.perf_counter() - t0,
    }
    from pipeline.model_stages import _provenance
    from pipeline.stages import write_json

    write_json(out / "sweep.json", _provenance("sweep", runs[0].cfg, True, **info))
    return {**info, "rows": rows, "columns": columns, "csv": str(csv_path), "json": str(out / "sweep.json"),
            "figure": [str(p) for p in fig_paths]}


def sweep_table(runs: Sequence[RunSpec], results: Sequence[dict], names: Sequence[str]) -> tuple[list, list]:
    """The columns and rows (dicts) of ``sweep.csv``."""
    metric_cols = sorted({c for res in results for c in res.get("metrics", {})},
                         key=lambda c: (c.rsplit("_", 1)[1], METRIC_NAMES.index(c.rsplit("_", 1)[0])))
    columns = list(names) + ["case"] + list(SUMMARY_COLUMNS) + metric_cols + list(TAIL_COLUMNS)
    rows = []
    for r, res in zip(runs, results):
        row = {n: r.values[n] for n in names}
        row["case"] = r.case
        summary = res.get("summary", {}) if res["ok"] else {}
        for c in SUMMARY_COLUMNS:
            row[c] = summary.get(c, math.nan)
        for c in metric_cols:
            row[c] = res.get("metrics", {}).get(c, math.nan)
        row["runtime_s"] = sum(s["wall_time_s"] for s in res.get("stages", []) if s["name"] != "detect"
                               and s["name"] != "track")
        row["status"] = "ok" if res["ok"] else "failed"
        row["error"] = "" if res["ok"] else f"{res.get('stage', '')}: {res['error']}"
        rows.append(row)
    return columns, rows


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.9g}"
    if isinstance(value, bool):
        return format_value(value)
    return str(value)


def write_rows(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    """Write rows as CSV atomically (floats with 9 significant digits, NaN as empty)."""
    import io

    from pipeline.stages import write_text

    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow([f"{row[c]:.3f}" if c == "runtime_s" else _cell(row.get(c)) for c in columns])
    return write_text(Path(path), buf.getvalue())


# --------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------
AXIS_LABELS = {
    "material.phi_mu_deg": r"interparticle friction angle $\phi_\mu$ (°)",
    "material.phi_uw_deg": r"rod–box friction angle $\phi_{uw}$ (°)",
    "material.phi_plate_deg": "rod–plate friction angle (°)",
    "test.surcharge_Pa": "surcharge (kPa)",
    "test.rate_m_per_s": "shear rate (mm/s)",
    "run.seed": "seed",
}
#: Display scale of a key's values (SI inside, the axis in the unit of its label).
AXIS_SCALE = {"test.surcharge_Pa": 1e-3, "test.rate_m_per_s": 1e3}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def save_figure_formats(fig, base: Path, formats=("png", "pdf")) -> list[Path]:
    """Write ``base.png`` and ``base.pdf`` atomically, with fixed metadata (no dates)."""
    from pipeline.figures import save_figure

    return save_figure(fig, base, formats=tuple(formats))


def sweep_figure(rows: Sequence[dict], names: Sequence[str]):
    """Peak stress ratios against each varied parameter: one panel per key, one line per
    case and combination of the other keys; apparent ratio filled, true ratio open."""
    from matplotlib.lines import Line2D

    from pipeline.figures import COLUMN_WIDTH_IN, DOUBLE_WIDTH_IN, PALETTE, _figure, _label_panels, style

    names = list(names) or ["case"]
    with style():
        n = len(names)
        width = COLUMN_WIDTH_IN if n == 1 else DOUBLE_WIDTH_IN
        fig = _figure(width, 0.75 * COLUMN_WIDTH_IN if n <= 2 else 0.75 * COLUMN_WIDTH_IN * math.ceil(n / 2))
        axes = fig.subplots(math.ceil(n / 2) if n > 2 else 1, min(n, 2), squeeze=False).ravel()
        for ax in axes[n:]:
            ax.set_visible(False)
        for ax, name in zip(axes, names):
            key = ALIASES.get(name, name) if name != "case" else "case"
            others = [m for m in names if m != name]
            groups: dict = {}
            for row in rows:
                groups.setdefault((row["case"],) + tuple(format_value(row[m]) for m in others), []).append(row)
            values = [row[name] for row in rows]
            numeric = all(_is_number(v) for v in values)
            cats = list(dict.fromkeys(format_value(v) for v in values))
            scale = AXIS_SCALE.get(key, 1.0)
            for g, (label, members) in enumerate(groups.items()):
                colour = PALETTE[g % len(PALETTE)]
                xs = [float(r[name]) * scale if numeric else cats.index(format_value(r[name])) for r in members]
                order = sorted(range(len(xs)), key=lambda i: xs[i])
                xs = [xs[i] for i in order]
                pa = [members[i]["peak_ratio_apparent"] for i in order]
                pt = [members[i]["peak_ratio_true"] for i in order]
                text = ", ".join([label[0]] + [f"{m}={v}" for m, v in zip(others, label[1:])])
                ax.plot(xs, pa, "-o", color=colour, label=text)
                ax.plot(xs, pt, "--o", color=colour, mfc="white")
            if not numeric:
                ax.set_xticks(range(len(cats)), cats)
            ax.set_xlabel(AXIS_LABELS.get(key, name))
            ax.set_ylabel(r"peak stress ratio $\tau/\sigma$ (–)")
            ax.set_ylim(bottom=0)
            handles, labels = ax.get_legend_handles_labels()
            kinds = [Line2D([], [], color="0.3", marker="o", label=r"$(\tau/\sigma)_a$"),
                     Line2D([], [], color="0.3", marker="o", mfc="white", ls="--", label=r"$(\tau/\sigma)_t$")]
            ax.legend(handles=kinds + (handles if len(groups) > 1 else []), loc="best")
        if n > 1:
            _label_panels(axes[:n])
    return fig


def write_sweep_figure(base: Path, rows: Sequence[dict], names: Sequence[str]) -> list[Path]:
    """``sweep_peak.png`` and ``.pdf`` from the rows of ``sweep.csv`` (failed runs left out)."""
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return []
    return save_figure_formats(sweep_figure(ok, names), base)
