"""Stage bookkeeping: each stage is a folder whose ``stage.json`` says what made it.

A stage is skipped when its folder holds a completed ``stage.json`` whose key matches the
key of its inputs now (the content hashes of its input files, its settings and the
toolkit's version); ``force`` redoes it. A stage that fails or is killed leaves
``completed: false`` and is redone (or resumed, where the stage itself can) next time.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

log = logging.getLogger(__name__)

STAGE_FILE = "stage.json"


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("rodshear")
    except Exception:  # running from a source tree that is not installed
        return "unknown"


def file_digest(path: Path) -> str:
    """SHA-256 of a file's content (not cached: file times are too coarse to trust)."""
    from dem.io import file_sha256

    return file_sha256(path)


def input_digests(inputs: Iterable[Path]) -> dict[str, str]:
    """SHA-256 of each input file, keyed by its path."""
    return {str(p): file_digest(Path(p)) for p in inputs}


def stage_key(inputs: Iterable[Path], settings: dict, digests: dict[str, str] | None = None) -> str:
    """The key of a stage: its input files' contents (``digests`` if already computed, from
    :func:`input_digests`), its settings and the toolkit's version."""
    inputs = [Path(p) for p in inputs]
    digests = input_digests(inputs) if digests is None else digests
    h = hashlib.sha256()
    for p in sorted(inputs):
        h.update(str(p.name).encode())
        h.update(digests[str(p)].encode())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    h.update(_version().encode())
    return h.hexdigest()


def output_folder(out_dir) -> Path:
    """``out_dir`` as a Path, refused (ConfigError) when it is an existing file; not created."""
    from pipeline.errors import ConfigError

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"output path {out} is a file; give a folder for -o")
    return out


def hold_folder(out_dir):
    """Context manager: create the output folder and keep other processes out of it
    (:func:`dem.io.hold_folder`; a second run into it is refused with one line)."""
    from dem.io import hold_folder as _dem_hold_folder

    return _dem_hold_folder(out_dir)


def atomic_write(path, write) -> Path:
    """The pipeline's atomic writer: ``write(tmp_path)`` on a temporary file next to ``path``
    (``.<name>.<random>.tmp``), flushed to disk, then renamed over ``path``; on any failure
    the temporary is removed and an existing ``path`` is left as it was.

    Parameters
    ----------
    path : str or Path
        The file to write (its folder is created if missing).
    write : callable
        ``write(tmp_path)`` writes the whole content to ``tmp_path``.
    """
    from dem.io import atomic_write as _dem_atomic_write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _dem_atomic_write(path, write)
    return path


def write_text(path, text: str) -> Path:
    """Write a UTF-8 text file atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented JSON, atomically (temporary name, then rename)."""
    text = json.dumps(data, indent=2, sort_keys=True, default=str)
    write_text(path, text)


@dataclass
class StageResult:
    """What happened to a stage: ``ran`` or ``skipped``, its folder, wall time and value;
    ``reason``: why a stage that had run before ran again (:func:`rerun_reason`), else ""."""

    name: str
    folder: Path
    status: str
    wall_time_s: float = 0.0
    value: object = None
    outputs: list = field(default_factory=list)
    reason: str = ""


def _flat(settings: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in settings.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


_ABSENT = object()  # a setting one of two records lacks


def _shown(value) -> str:
    if value is _ABSENT:
        return "(none)"
    if isinstance(value, float):
        return f"{value:.6g}"
    text = json.dumps(value, default=str)
    return text if len(text) <= 30 else text[:27] + "..."


#: At most this many changed settings are named in a reason (then "and N more").
REASON_MAX_KEYS = 3


def rerun_reason(old: dict, digests: dict[str, str], settings: dict, missing: list[str], force: bool) -> str:
    """Why a stage whose folder holds the record ``old`` (its ``stage.json``, {} if none) runs
    again: the first that applies of --force, an interrupted run, another rodshear version,
    changed input files (``digests``: :func:`input_digests`), changed settings (named,
    old -> new), missing outputs; "" for a stage that never ran."""
    if force:
        return "--force"
    if not old:
        return ""
    if not old.get("completed"):
        return "the last run of it did not finish"
    if "version" in old and old["version"] != _version():
        return f"rodshear {old['version']} made it, this is {_version()}"
    old_digests = old.get("input_digests")
    if isinstance(old_digests, list):
        # by content, not path: a moved or copied output folder changes every path
        known = set(old_digests)
        changed = sorted("/".join(Path(n).parts[-2:]) for n, d in digests.items() if d not in known)
        if changed:
            return "input changed: " + ", ".join(changed[:REASON_MAX_KEYS])
    if isinstance(old.get("settings"), dict):
        a, b = _flat(old["settings"]), _flat(json.loads(json.dumps(settings, default=str)))
        keys = sorted(k for k in a.keys() | b.keys() if a.get(k, _ABSENT) != b.get(k, _ABSENT))
        if keys:
            parts = [f"{k} {_shown(a.get(k, _ABSENT))} -> {_shown(b.get(k, _ABSENT))}" for k in keys[:REASON_MAX_KEYS]]
            more = f" and {len(keys) - REASON_MAX_KEYS} more" if len(keys) > REASON_MAX_KEYS else ""
            return "settings changed: " + ", ".join(parts) + more
    if missing:
        return "output missing: " + ", ".join(missing[:REASON_MAX_KEYS])
    return "its inputs changed" if isinstance(old_digests, list) else "its record is of an earlier rodshear"


def run_stage(name: str, folder: Path, inputs: Iterable[Path], settings: dict, fn: Callable[[Path], object],
              force: bool = False, outputs: Iterable[str] = ()) -> StageResult:
    """Run ``fn(folder)`` unless the folder already holds this stage's result.

    Parameters
    ----------
    name : str
        Stage name (for messages).
    folder : Path
        The stage's output folder.
    inputs : iterable of Path
        Files the stage reads (their contents enter the key).
    settings : dict
        JSON-serialisable settings the result depends on.
    fn : callable
        ``fn(folder) -> value``; a JSON-serialisable value is stored and returned again when
        the stage is skipped.
    force : bool
        Redo the stage even if it is up to date.
    outputs : iterable of str
        Files (relative to ``folder``) that must exist for the stage to count as done.
    """
    folder = Path(folder)
    inputs = [Path(p) for p in inputs]
    outputs = list(outputs)
    digests = input_digests(inputs)
    key = stage_key(inputs, settings, digests)
    record = folder / STAGE_FILE
    old = {}
    if record.is_file():
        try:
            old = json.loads(record.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            old = {}
    missing = [o for o in outputs if not (folder / o).exists()]
    if not force and old.get("key") == key and old.get("completed") and not missing:
        log.info("%s: up to date, skipped", name)
        return StageResult(name, folder, "skipped", old.get("wall_time_s", 0.0), old.get("value"), outputs)
    reason = rerun_reason(old, digests, settings, missing, force)
    if reason:
        log.info("%s: runs again (%s)", name, reason)
    folder.mkdir(parents=True, exist_ok=True)
    from dem.io import remove_temporaries

    remove_temporaries(folder)  # half-written files of a run that was killed in this stage
    write_json(record, {"stage": name, "key": key, "completed": False, "started": time.time()})
    t0 = time.perf_counter()
    value = fn(folder)
    wall = time.perf_counter() - t0
    try:
        json.dumps(value, default=float)
        stored = value
    except (TypeError, ValueError):
        stored = None
    write_json(record, {"stage": name, "key": key, "completed": True, "wall_time_s": wall, "value": stored,
                         "inputs": [str(p) for p in inputs], "input_digests": sorted(digests.values()),
                         "settings": settings, "version": _version()})
    return StageResult(name, folder, "ran", wall, value, outputs, reason)
