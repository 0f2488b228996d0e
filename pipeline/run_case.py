"""``rodshear run``: a case folder through detection, settling, shearing, tracking and comparison.

Stages and their folders under ``OUT``::

    detect/            particles.csv, particles.summary.json, overlay.png
    settle_phi16/      settled state per friction angle (settle each from the photo)
    shear_phi16/       the shear test per friction angle
    track/             tracks_x040.csv per photo during shearing (cumulative field)
    compare/           compare_x040.csv per photo, metrics.csv (main friction angle)
    figures/           fig03..fig13 (PNG, and SVG with --vector)
    report.html        one self-contained page
    run.json           provenance, stage list with timings

A stage whose inputs and settings are unchanged is skipped (:mod:`pipeline.stages`);
``force`` redoes every stage; an interrupted shear stage resumes from its checkpoint.

Killed at any moment (even ``kill -9``), the same command again gives the outputs of an
uninterrupted run, byte for byte (wall-clock times and ``report.html``'s date aside): every
file is written atomically, a stage that was running is redone (settling, tracking, ...) or
resumed (shearing, from its last sound checkpoint), the temporaries of a killed writer are
removed when its stage runs again, and the worker processes die with the parent, so no
orphan writes into the folders the next run uses (``tests/test_survival.py``).
"""

from __future__ import annotations

import json
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from imaging.errors import ImagingError
from imaging.io import near_names
from pipeline import compare as cmp
from pipeline.case import (DETECT_KEYS, SETTLE_KEYS, case_path, detect_options, friction_angles, load_config,
                           resolve_threads, stage_settings, table_lens, track_settings, usable_cores)
from pipeline.errors import ConfigError
from pipeline.stages import StageResult, hold_folder, output_folder, run_stage
from pipeline.track_checks import camera_mask, camera_note, lower_half, tracking_notes

log = logging.getLogger(__name__)

#: Share of the rods of the first photo that must link in a later photo; below it the photo
#: probably shows another specimen and the report says so.
MIN_LINKED_SHARE = 0.5


def phi_tag(phi: float) -> str:
    """Folder tag of a friction angle: 16 -> ``phi16``, 8 -> ``phi08``, 12.5 -> ``phi12.5``."""
    return f"phi{phi:02.0f}" if float(phi).is_integer() else f"phi{phi:g}"


def photo_tag(x_m: float) -> str:
    """File tag of a photo's shear displacement: 0.004 m -> ``x040`` (tenths of a mm)."""
    return f"x{round(x_m * 1e4):03d}"


def load_case(case_dir, overrides=None) -> tuple[dict, Path]:
    """Read and check a case folder: ``case.toml`` and the photos it lists.

    Raises
    ------
    ConfigError
        No such folder, no ``case.toml``, no photo listed, or a listed photo missing.
    """
    case = Path(case_dir)
    if not case.is_dir():
        raise ConfigError(f"case folder not found: {case}")
    toml = case / "case.toml"
    if not toml.is_file():
        raise ConfigError(f"{case} has no case.toml; write one with [photos] before = \"photo.jpg\" "
                          "(see sample_images/case1/case.toml)")
    cfg = load_config(toml, overrides)
    before = cfg["photos"]["before"]
    if not before:
        raise ConfigError(f"{toml} names no photo: set [photos] before = \"<photo before shearing>\"")
    for name in [before] + [p["file"] for p in cfg["photos"]["during"]]:
        path = case_path(case, name, "photo")
        if not path.is_file():
            raise ConfigError(f"photo listed in case.toml not found: {case / name}{near_names(path)}")
    xs = [p["x_m"] for p in cfg["photos"]["during"]]
    if len(set(photo_tag(x) for x in xs)) != len(xs):
        raise ConfigError("two [[photos.during]] entries have the same x_m; give each photo its own displacement")
    return cfg, case


def check_photo_sizes(before: Path, during: list[Path]) -> None:
    """All photos of a case must come from one camera set-up: same pixel size (checked first,
    before any stage runs)."""
    from imaging.io import read_image

    shape = read_image(before).shape[:2]
    for p in during:
        other = read_image(p).shape[:2]
        if other != shape:
            raise ImagingError(f"photo {p.name} is {other[1]}x{other[0]} px but the photo before shearing "
                               f"{before.name} is {shape[1]}x{shape[0]} px; use photos from the same camera set-up")


def photos_reached(during: list[dict], x_max_m: float) -> list[dict]:
    """The photos during shearing whose displacement the model's test reaches
    (:func:`dem.shear.reaches`, the rule of its snapshots)."""
    from dem.shear import reaches

    return [p for p in during if reaches(p["x_m"], x_max_m)]


def _shear_config(cfg: dict) -> dict:
    """The shear stage's config: snapshots at every photo's displacement as well."""
    from dem.shear import reaches

    out = json.loads(json.dumps(cfg))
    xs = sorted(set(out["test"]["snapshots_m"]) | {p["x_m"] for p in cfg["photos"]["during"]})
    out["test"]["snapshots_m"] = [x for x in xs if reaches(x, out["test"]["x_max_m"])]
    return out


def run_case(case_dir, out_dir, overrides=None, force: bool = False, vector: bool = False,
             progress_factory=None) -> dict:
    """Run the whole chain on a case folder; returns the run summary (also in ``run.json``).

    Parameters
    ----------
    case_dir : path
        The case folder (``case.toml`` and photos).
    out_dir : path
        Output folder.
    overrides : list of str, optional
        ``section.key=value`` overrides of the case file.
    force : bool
        Redo every stage.
    vector : bool
        Also write SVG figures.
    progress_factory : callable, optional
        ``progress_factory(stage_name, total, unit)`` -> context manager yielding an object
        with ``.to(value)``; the CLI passes tqdm bars.
    """
    t0 = time.perf_counter()
    cfg, case = load_case(case_dir, overrides)
    out = output_folder(out_dir)
    photo_before = case / cfg["photos"]["before"]
    during = sorted(cfg["photos"]["during"], key=lambda p: p["x_m"])
    check_photo_sizes(photo_before, [case / p["file"] for p in during])
    from pipeline.figures import load_apparatus_record, record_ratio_note
    from pipeline.model_stages import preset_note

    # read by the figures at the end: refused now, not then
    record = load_apparatus_record(case / "apparatus.csv", cfg["apparatus"]["width_m"])
    notes = [n for n in (record_ratio_note(record, cfg["test"]["surcharge_Pa"], cfg["apparatus"]["width_m"]),
                         preset_note(cfg)) if n]
    for note in notes:
        log.warning("%s", note)
    # the folder is made only once every input has passed its checks; held, so that a second
    # run into it is refused instead of deleting this one's temporaries
    with hold_folder(out):
        return _run_chain(case, cfg, out, photo_before, during, force, vector, progress_factory or _no_progress, t0,
                          notes)


def _run_chain(case: Path, cfg: dict, out: Path, photo_before: Path, during: list, force: bool, vector: bool,
               bars, t0: float, notes: list[str]) -> dict:
    """The stages of :func:`run_case`, in its held output folder; ``notes``: the warnings
    of the input checks, for the report."""
    from imaging.io import read_image
    from pipeline.model_stages import read_particle_table, span_warning

    stages: list[StageResult] = []
    warnings: list[str] = list(notes)

    # ---- detection
    def do_detect(folder: Path):
        return _detect(read_image(photo_before, mirror=cfg["imaging"]["mirror"]), cfg, folder)

    stages.append(run_stage("detect", out / "detect", [photo_before], stage_settings(cfg, DETECT_KEYS), do_detect,
                            force, outputs=["particles.csv"]))
    particles = out / "detect" / "particles.csv"
    warnings += [f"photo {photo_before.name}: {w}" for w in (stages[-1].value or {}).get("warnings", [])]
    narrow = span_warning(read_particle_table(particles), cfg["apparatus"]["width_m"])
    if narrow:  # said here once, not by each friction angle's settling
        log.warning("%s", narrow)
        warnings.append(f"photo {photo_before.name}: {narrow}")

    # ---- model stages, per friction angle (in parallel processes, one per angle and core)
    phis = friction_angles(cfg)
    workers = min(len(phis), usable_cores()) if cfg["run"]["processes"] == 0 else cfg["run"]["processes"]
    # run.threads = 0: the cores shared among the runs that go in parallel
    cfg = resolve_threads(cfg, min(workers, len(phis)))
    shear_cfg = _shear_config(cfg)
    jobs = [(phi, particles, out, cfg, shear_cfg, force) for phi in phis]
    if workers > 1 and len(jobs) > 1:
        stages += _model_chains_parallel(jobs, workers, bars)
    else:
        for job in jobs:
            stages += _model_chain(job, bars)

    # ---- tracking
    track_inputs = [photo_before, particles] + [case / p["file"] for p in during]

    def do_track(folder: Path):
        return _track(photo_before, [case / p["file"] for p in during], during, particles, cfg, folder)

    if during:
        st = run_stage("track", out / "track", track_inputs,
                       track_settings(cfg, particles), do_track, force,
                       outputs=[f"tracks_{photo_tag(p['x_m'])}.csv" for p in during])
        stages.append(st)
        for item in (st.value or {}).get("photos", []):
            if item["linked_share"] < MIN_LINKED_SHARE:
                warnings.append(f"photo {item['file']}: only {item['linked']} of {item['rods']} rods could be linked "
                                "to the photo before shearing; it may show another specimen")
            warnings += [f"{note}; the model is compared at x_m" for note in tracking_notes(item)]
            if "camera" in item and not item["camera"]["measured"]:
                warnings.append(f"photo {item['file']}: the camera's motion could not be measured "
                                f"({item['camera']['note']}); its tracks are not corrected for it")

    # ---- comparison (main friction angle), at the photos the model's test reaches
    main_tag = phi_tag(phis[0])
    reached = photos_reached(during, cfg["test"]["x_max_m"])
    if len(reached) < len(during):
        beyond = ", ".join(f"{p['file']} ({p['x_m'] * 100:g} cm)" for p in during if p not in reached)
        msg = (f"photos beyond test.x_max_m = {cfg['test']['x_max_m'] * 100:g} cm are tracked but not compared: "
               f"{beyond}; raise test.x_max_m to compare them")
        log.warning("%s", msg)
        warnings.append(msg)
    during = reached
    if during:
        cmp_inputs = [out / "track" / f"tracks_{photo_tag(p['x_m'])}.csv" for p in during]
        cmp_inputs += [out / f"shear_{main_tag}" / "timeseries.csv", out / f"settle_{main_tag}" / "state.npz"]

        def do_compare(folder: Path):
            return _compare(out, main_tag, during, folder)

        stages.append(run_stage("compare", out / "compare", cmp_inputs, {"phi": phis[0]}, do_compare, force,
                                outputs=["metrics.csv"]))

    # ---- figures and report
    fig_inputs = [p for st in stages for p in _stage_files(st)]

    def do_figures(folder: Path):
        return _figures_and_report(case, cfg, out, phis, during, folder, vector, warnings, stages)

    stages.append(run_stage("figures", out / "figures", fig_inputs, {"vector": vector, "warnings": warnings},
                            do_figures, force, outputs=["../report.html"]))
    summary = {
        "case": str(case), "out": str(out), "wall_time_s": time.perf_counter() - t0, "warnings": warnings,
        "stages": [{"name": s.name, "status": s.status, "wall_time_s": s.wall_time_s, "folder": str(s.folder),
                    "reason": s.reason}
                   for s in stages],
    }
    from pipeline.model_stages import _provenance
    from pipeline.stages import write_json

    write_json(out / "run.json", _provenance("run", cfg, True, **summary))
    return summary


def _model_chains_parallel(jobs: list, workers: int, bars) -> list[StageResult]:
    """Run the friction angles' model chains in worker processes, relaying their progress.

    The workers die with this process (:func:`_worker_init`): after a ``kill -9`` no orphan
    keeps writing into the stage folders that the next run resumes from.
    """
    import contextlib
    import multiprocessing
    import queue
    from concurrent.futures import wait

    log.info("model stages of %d friction angles in %d processes", len(jobs), workers)
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    with contextlib.ExitStack() as open_bars:
        shown: dict = {}
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                 initargs=(q, os.getpid(), _log_level())) as pool:
            futures = [pool.submit(_model_chain_in_worker, job) for job in jobs]
            pending = set(futures)
            try:
                while True:
                    while True:
                        try:
                            name, total, unit, value = q.get_nowait()
                        except queue.Empty:
                            break
                        if name not in shown:
                            shown[name] = open_bars.enter_context(bars(name, total, unit))
                        shown[name].to(value)
                    if not pending:
                        break
                    _, pending = wait(pending, timeout=0.5)
            except BaseException:
                # Ctrl-C or SIGTERM here: stop the workers now rather than wait for their
                # tests to end (each has its last checkpoint; writes are atomic)
                for proc in list(pool._processes.values()):
                    proc.terminate()
                pool.shutdown(wait=True, cancel_futures=True)
                raise
            return [st for f in futures for st in f.result()]


#: The progress queue of a model worker process (set by :func:`_worker_init`).
_WORKER_QUEUE = None
#: How often a worker checks that its parent is alive, s (where the kernel cannot tell it).
PARENT_POLL_S = 0.2


def _log_level() -> int | None:
    """The parent's log level if it logs anywhere (the CLI does), for its workers."""
    root = logging.getLogger()
    return root.getEffectiveLevel() if root.handlers else None


def _worker_init(progress_queue, parent_pid: int, log_level: int | None = None) -> None:
    """Initialise a model worker: keep its progress queue, log like the parent (to the same
    stderr), and tie its life to the parent's."""
    import signal

    global _WORKER_QUEUE
    _WORKER_QUEUE = progress_queue
    # Ctrl-C reaches the whole process group: the parent alone handles it and ends the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if log_level is not None:
        logging.basicConfig(level=log_level, format="%(levelname)s: %(message)s")
    _die_with_parent(parent_pid)


def _die_with_parent(parent_pid: int) -> None:
    """End this process as soon as ``parent_pid`` is gone (a SIGKILLed parent cannot stop its
    pool). On Linux the kernel sends SIGKILL at the parent's death (PR_SET_PDEATHSIG);
    elsewhere, and as a back-up, a daemon thread polls the parent id."""
    import signal
    import threading

    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError, TypeError):  # not Linux
        pass
    if os.getppid() != parent_pid:  # the parent died before we got here
        os._exit(1)

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="rodshear-parent-watch", daemon=True).start()


def _model_chain_in_worker(job) -> list[StageResult]:
    return _model_chain(job, None, _WORKER_QUEUE)


class _QueueBars:
    """A progress factory for a worker process: sends (name, total, unit, value) to the parent."""

    def __init__(self, q):
        self.q = q

    def __call__(self, name, total, unit):
        import contextlib

        q = self.q

        class _Bar:
            def to(self, value):
                q.put((name, total, unit, float(value)))

        return contextlib.nullcontext(_Bar())


def _model_chain(job, bars=None, progress_queue=None) -> list[StageResult]:
    """Settle and shear for one friction angle (a process-pool task: arguments are plain data)."""
    from pipeline.model_stages import run_settle

    phi, particles, out, cfg, shear_cfg, force = job
    bars = bars or (_QueueBars(progress_queue) if progress_queue is not None else _no_progress)
    tag = phi_tag(phi)
    cfg_phi = json.loads(json.dumps(cfg))
    cfg_phi["material"]["phi_mu_deg"] = phi
    run_settings = {"seed": cfg["run"]["seed"], "threads": cfg["run"]["threads"]}

    def do_settle(folder: Path):
        with bars(f"settle {tag}", 1.0, "of max time") as bar:
            return _small(run_settle(particles, folder, cfg_phi, progress=bar.to, check_span=False))

    chain = [run_stage(f"settle_{tag}", out / f"settle_{tag}", [particles], stage_settings(cfg_phi, SETTLE_KEYS),
                       do_settle, force, outputs=["state.npz"])]
    sc = json.loads(json.dumps(shear_cfg))
    sc["material"]["phi_mu_deg"] = phi
    chain.append(shear_stage(f"shear_{tag}", out / f"settle_{tag}", out / f"shear_{tag}", sc,
                             run_settings, force, bars))
    return chain


def shear_stage(name: str, settle_dir: Path, folder: Path, shear_cfg: dict, run_settings: dict, force: bool = False,
                bars=None) -> StageResult:
    """The shear test of a settled state as a cached stage that resumes from its checkpoint.

    ``shear_cfg`` is the configuration with the friction angle to use in
    ``material.phi_mu_deg``; ``run_settings`` the ``run`` keys that enter the stage's key.
    The stage is complete only with every file a later stage reads (record, summary, final
    state and every snapshot); checkpoints of another run are dropped first.
    """
    from pipeline.model_stages import run_shear

    bars = bars or _no_progress
    sc = shear_cfg
    phi = float(sc["material"]["phi_mu_deg"])

    def do_shear(folder: Path):
        with bars(name.replace("_", " "), sc["test"]["x_max_m"] * 100, "cm") as bar:
            return run_shear(settle_dir, folder, sc, phi_mu_deg=phi, resume=True,
                             progress=lambda x, xm: bar.to(x * 100))

    settings = {k: sc[k] for k in ("material", "test")}
    settings["run"] = run_settings
    inputs = [Path(settle_dir) / "state.npz"]
    _drop_foreign_checkpoints(folder, inputs, settings, force)
    snaps = ["A", "C"] + [photo_tag(x) for x in sc["test"]["snapshots_m"]]
    return run_stage(name, folder, inputs, settings, do_shear, force,
                     outputs=["timeseries.csv", "summary.json", "final_state.npz"]
                     + [f"snapshots/{n}.npz" for n in snaps])


def _drop_foreign_checkpoints(folder: Path, inputs: list, settings: dict, force: bool) -> None:
    """Delete the shear checkpoints of a folder unless they belong to this very stage: the
    interrupted stage had the key the stage has now. A changed input or setting, or
    ``force``, starts the test afresh instead of resuming another run's checkpoint."""
    from dem import io as dem_io
    from dem.shear import CHECKPOINT_FILE, EXTEND_FILE
    from pipeline.stages import STAGE_FILE, stage_key

    if force:  # --force: no going on from the finished test either (ShearTest's EXTENSION)
        (folder / EXTEND_FILE).unlink(missing_ok=True)
    ck = folder / CHECKPOINT_FILE
    if not (ck.exists() or dem_io.previous_checkpoint(ck).exists()):
        return
    same = False
    if not force and (folder / STAGE_FILE).is_file():
        try:
            old = json.loads((folder / STAGE_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = {}
        same = old.get("key") == stage_key(inputs, settings)
    if not same:
        log.info("%s: checkpoints of another run removed; the shear test starts afresh", folder)
        dem_io.remove_checkpoints(ck)


def _no_progress(name, total, unit):
    import contextlib

    class _Null:
        def to(self, value):
            pass

    return contextlib.nullcontext(_Null())


def _small(report: dict) -> dict:
    return {k: v for k, v in report.items() if k != "history"}


def _stage_files(st: StageResult) -> list[Path]:
    return [st.folder / o for o in st.outputs if (st.folder / o).is_file()]


def _detect(image, cfg: dict, folder: Path) -> dict:
    from imaging.detect import detect

    res = detect(image, **detect_options(cfg["imaging"], cfg["apparatus"]["width_m"], image.shape[1]))
    return json.loads(json.dumps(res.write_outputs(folder / "particles.csv", image, folder / "overlay.png"),
                                 default=str))


def _track(photo_before: Path, photos: list[Path], during: list[dict], particles: Path, cfg: dict,
           folder: Path) -> dict:
    from imaging.io import read_image
    from imaging.track import rods_from_table, track_series
    from pipeline.model_stages import read_particle_table

    mirror = cfg["imaging"]["mirror"]
    before = read_image(photo_before, mirror=mirror)
    afters = []
    for p in photos:
        img = read_image(p, mirror=mirror)
        if img.shape[:2] != before.shape[:2]:
            raise ImagingError(f"photo {p.name} is {img.shape[1]}x{img.shape[0]} px but the photo before shearing is "
                               f"{before.shape[1]}x{before.shape[0]} px; use photos from the same camera set-up")
        afters.append(img)
    rods = rods_from_table(particles, lens_k=table_lens(cfg["imaging"]))
    fixed = camera_mask(cfg, before.shape, rods)
    results = track_series(before, afters, rods, fixed_mask=fixed)
    photos_info = []
    table = read_particle_table(particles)
    for p, d, res in zip(photos, during, results):
        res.write_csv(folder / f"tracks_{photo_tag(d['x_m'])}.csv")
        linked = int(np.count_nonzero(res.linked))
        photos_info.append({"file": p.name, "x_m": d["x_m"], "rods": len(res), "linked": linked,
                            "linked_share": linked / max(1, len(res)),
                            **lower_half(res, table, cfg["apparatus"]["lower_depth_m"])})
        if fixed is not None:
            photos_info[-1]["camera"] = res.summary["camera"]
            log.info("%s: %s", p.name, camera_note(res.summary["camera"]))
    return {"photos": photos_info}


def _compare(out: Path, tag: str, during: list[dict], folder: Path) -> dict:
    return compare_snapshots(out / f"settle_{tag}", out / f"shear_{tag}", out / "track", during, folder)


def compare_snapshots(settle_dir: Path, shear_dir: Path, track_dir: Path, during: list[dict], folder: Path) -> dict:
    """Compare the shear test's snapshots with the tracked photos; writes ``compare_xNNN.csv``
    and ``metrics.csv`` into ``folder`` and returns ``{"rows": metrics rows}``.

    ``settle_dir`` holds ``state.npz``, ``shear_dir`` the ``snapshots/`` (A and one per photo),
    ``track_dir`` the ``tracks_xNNN.csv`` of every photo in ``during``.
    """
    from dem import io as dem_io

    meta = dem_io.read_state_file(Path(settle_dir) / "state.npz")
    app = meta.metadata["apparatus"]
    plane = app["lower_depth"] + 0.5 * app["gap"]
    state = meta.state
    half = cmp.SHEAR_ZONE_HALF_WIDTH_D * 2.0 * float(state.discs.r.max())
    snaps = Path(shear_dir) / "snapshots"
    with np.load(snaps / "A.npz", allow_pickle=False) as a:
        snap_a = dict(a)
    rows = []
    for d in during:
        name = photo_tag(d["x_m"])
        with np.load(snaps / f"{name}.npz", allow_pickle=False) as s:
            snap_x = dict(s)
        d_sim, rot_sim = cmp.model_motion(snap_a, snap_x)
        tr = np.atleast_1d(np.genfromtxt(Path(track_dir) / f"tracks_{name}.csv", delimiter=",", names=True,
                                         dtype=None, encoding="utf-8", missing_values="", filling_values=np.nan))
        track = {"id": tr["id"], "dx_m": tr["dx_m"], "dy_m": tr["dy_m"], "dtheta_deg": tr["dtheta_deg"],
                 "quality": tr["quality"]}
        table = cmp.compare_photo(track, state.discs.ids, snap_a["xy_m"], d_sim, rot_sim, plane, half)
        cmp.write_table(folder / f"compare_{name}.csv", table)
        rows += cmp.metrics_rows(table, d["x_m"])
    cmp.write_metrics(folder / "metrics.csv", rows)
    return {"rows": rows}


def _figures_and_report(case, cfg, out, phis, during, folder, vector, warnings, stages) -> dict:
    from imaging.io import read_image
    from pipeline.figures import write_figures
    from pipeline.report import write_case_report

    main = phi_tag(phis[0])
    shear_dirs = [out / f"shear_{phi_tag(p)}" for p in phis]
    apparatus = case / "apparatus.csv"
    fs = write_figures(out, settle_dir=out / f"settle_{main}", shear_dirs=shear_dirs,
                       photo=read_image(case / cfg["photos"]["before"], mirror=cfg["imaging"]["mirror"]),
                       particles_csv=out / "detect" / "particles.csv",
                       compare_dir=out / "compare" if during else None,
                       apparatus_csv=apparatus if apparatus.is_file() else None, vector=vector)
    timings = {s.name: s.wall_time_s for s in stages}
    path = write_case_report(out, particles_csv=out / "detect" / "particles.csv", settle_dir=out / f"settle_{main}",
                             shear_dirs=shear_dirs, compare_dir=out / "compare" if during else None, figure_set=fs,
                             timings=timings, extra_warnings=warnings, title=f"rodshear report: {case.name}")
    return {"report": str(path), "figures": sorted(p.name for p in (out / "figures").glob("*.png"))}
