"""State files (exact round trip) and ParaView snapshots of a DEM model.

State files
-----------
:func:`save_state` writes a :class:`dem.model.State` -- discs, rigid bodies, the
contact history (tangential spring displacement and reference overlap ``delta0``),
time, step count and the energy ledger -- and optionally the
:class:`dem.model.ContactLaw` and a JSON-able metadata dict, to one ``.npz`` file
(NumPy's zip of ``.npy`` arrays, no pickle). Every float is stored as the float64 it
was, so :func:`load_state` gives back bitwise-equal arrays. The file carries

* a format name and version (:data:`STATE_FORMAT`, :data:`STATE_FORMAT_VERSION`),
* the field names of the model classes it was written from,
* a SHA-256 checksum over every stored array (names, dtypes, shapes, bytes), and a
  SHA-256 of the whole archive in its zip comment (so any changed byte is caught),

and a file of another format, another version, another model layout, or with any
byte changed, or truncated, is refused with a one-line :class:`dem.errors.DEMError`.
Files are written atomically (temporary file in the same folder, then ``os.replace``).

ParaView snapshots
------------------
:class:`VTKSeries` writes, per snapshot, three VTK XML UnstructuredGrid files with
meshio (``.vtu``; meshio has no ``.vtp`` writer, and ParaView treats both alike):

* ``<name>_particles_<k>.vtu`` -- one vertex per disc; point data ``radius`` (m),
  ``velocity`` (m/s, 3 components, z = 0), ``rotation`` (rad, CCW), ``omega`` (rad/s),
  ``mass`` (kg/m), ``group``, ``id``, ``fixed``. Show with the "Point Gaussian"
  representation scaled by ``radius``.
* ``<name>_contacts_<k>.vtu`` -- one line per contact (disc centre to disc centre, or
  disc centre to the contact point on a wall); cell data ``fn``, ``ft`` (N/m),
  ``force`` (N/m, vector on the first disc), ``force_magnitude``, ``kind``, and, for
  stored history entries, ``shear`` and ``delta0`` (m).
* ``<name>_bodies_<k>.vtu`` -- one polygon per closed body outline, one polyline (line
  cells) per open one; cell data ``body`` (index), ``motion`` (0 fixed, 1 prescribed,
  2 free), ``velocity`` (m/s).

and keeps ``<name>_particles.pvd`` (and the contacts and bodies ones), the ParaView
time-series index, up to date after every snapshot (each rewritten atomically).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io as io_module
import json
import logging
import math
import os
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import meshio
import numpy as np

from dem.errors import DEMError
from dem.model import (
    KIND_DISC_CORNER,
    KIND_DISC_DISC,
    KIND_DISC_EDGE,
    MOTION_CODES,
    Body,
    ContactLaw,
    ContactParams,
    Contacts,
    Discs,
    EnergyLedger,
    State,
)

log = logging.getLogger(__name__)

__all__ = [
    "STATE_FORMAT",
    "STATE_FORMAT_VERSION",
    "LoadedState",
    "VTKSeries",
    "contact_lines",
    "atomic_write",
    "hold_folder",
    "load_checkpoint",
    "load_state",
    "read_state_file",
    "remove_temporaries",
    "save_checkpoint",
    "state_digest",
    "write_text",
    "save_state",
    "write_pvd",
    "write_vtk_snapshot",
]

#: Format name stored in every state file.
STATE_FORMAT = "rodshear-state"
#: Version of the state file layout; bump it when the stored keys change meaning.
STATE_FORMAT_VERSION = 1

_META = "meta/"
#: Suffix of the temporary files of :func:`atomic_write` (see :func:`remove_temporaries`).
TEMP_SUFFIX = ".tmp"
#: Zip comment prefix of the whole-file SHA-256 digest.
_DIGEST_TAG = b"rodshear-sha256:"
#: The empty file in an output folder whose lock marks it as being written (:func:`hold_folder`).
LOCK_FILE = ".rodshear.lock"
#: folders this process holds (resolved path -> depth), so that holding is re-entrant
_HELD: dict[str, int] = {}


# --------------------------------------------------------------------------------------
# Atomic writes
# --------------------------------------------------------------------------------------
def atomic_write(path: Path, write, suffix: str = "") -> None:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then move it in place."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise DEMError(f"output folder {folder} does not exist; create it first")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + TEMP_SUFFIX, dir=folder)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp creates 0600; give a normal file's mode
        os.replace(tmp_path, path)
    except BaseException as exc:
        tmp_path.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None:
            # a failed write into an open file (a full disk) names no file: name it
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise


@contextlib.contextmanager
def hold_folder(folder):
    """Create ``folder`` and keep every other process out of it while the block runs.

    Two runs writing into one folder would mix their outputs, and each would delete the
    other's half-written temporaries (a run removes those a killed run left, see
    :func:`remove_temporaries`); the second run is refused with a :class:`DEMError`
    instead. The lock is the operating system's (``flock`` on the empty file
    :data:`LOCK_FILE`, which stays in the folder): it ends with the process that holds
    it, so a killed run leaves none behind. Holding is re-entrant within a process; where
    the system has no ``flock`` (Windows), nothing is locked.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = str(folder.resolve())
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not on POSIX
        fcntl = None
    if fcntl is None or key in _HELD:
        _HELD[key] = _HELD.get(key, 0) + 1
        try:
            yield folder
        finally:
            _HELD[key] -= 1
            if not _HELD[key]:
                del _HELD[key]
        return
    fd = os.open(folder / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DEMError(f"{folder} is being written by another rodshear process; wait for it to finish, "
                           "or write to another folder (-o)") from None
        _HELD[key] = 1
        try:
            yield folder
        finally:
            del _HELD[key]
    finally:
        os.close(fd)  # releases the lock


def write_text(path: Path, text: str) -> None:
    """Write a UTF-8 text file atomically (:func:`atomic_write`)."""
    atomic_write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def remove_temporaries(folder, recursive: bool = True) -> int:
    """Delete the temporary files a killed writer left in ``folder``; returns how many.

    Every atomic writer of the toolkit names its temporary ``.<name>.<random>.tmp`` (or
    ``...tmp.<ext>``) next to the target, so a leftover can only come from a writer that
    died before its rename. Call it only on a folder no live process is writing.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    pattern = "**/.*.tmp*" if recursive else ".*.tmp*"
    count = 0
    for p in folder.glob(pattern):
        if p.is_file() and (p.name.endswith(TEMP_SUFFIX) or ".tmp." in p.name):
            p.unlink(missing_ok=True)
            count += 1
    if count:
        log.info("removed %d temporary file(s) left by an interrupted run in %s", count, folder)
    return count


# --------------------------------------------------------------------------------------
# State files
# --------------------------------------------------------------------------------------
@dataclasses.dataclass
class LoadedState:
    """What a state file holds.

    Attributes
    ----------
    state : dem.model.State
    law : dem.model.ContactLaw or None
        The contact law, if it was saved.
    metadata : dict
        The JSON metadata saved with the state (empty if none).
    """

    state: State
    law: ContactLaw | None
    metadata: dict


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for key in sorted(arrays):
        if key == _META + "checksum":
            continue
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(b"\0" + a.dtype.str.encode() + b"\0" + repr(a.shape).encode() + b"\0")
        h.update(a.tobytes())
    return h.hexdigest()


def _field_names(cls) -> np.ndarray:
    return np.array([f.name for f in dataclasses.fields(cls)])


def _pack_bodies(bodies: list[Body], out: dict) -> None:
    out["bodies/count"] = np.array(len(bodies), np.int64)
    for f in dataclasses.fields(Body):
        name = f.name
        if name == "vertices":
            verts = [b.vertices for b in bodies]
            out["bodies/vertices"] = np.concatenate(verts) if verts else np.zeros((0, 2))
            out["bodies/vertex_count"] = np.array([len(v) for v in verts], np.int64)
            continue
        values = [getattr(b, name) for b in bodies]
        if not values:
            out[f"bodies/{name}"] = np.zeros(0)
            continue
        first = values[0]
        if isinstance(first, str):
            arr = np.array(values, dtype=str)
        elif isinstance(first, (bool, np.bool_)):
            arr = np.array(values, dtype=np.bool_)
        elif isinstance(first, (int, np.integer)):
            arr = np.array(values, dtype=np.int64)
        elif isinstance(first, (float, np.floating)):
            arr = np.array(values, dtype=np.float64)
        elif isinstance(first, tuple):
            arr = np.array(values)
        elif isinstance(first, np.ndarray):
            arr = np.stack([np.asarray(v) for v in values])
        else:
            raise DEMError(f"Body.{name} of type {type(first).__name__} cannot be saved in a state file")
        out[f"bodies/{name}"] = arr


def _unpack_bodies(data: dict) -> list[Body]:
    count = int(data["bodies/count"])
    if count == 0:
        return []
    counts = data["bodies/vertex_count"]
    starts = np.concatenate([[0], np.cumsum(counts)])
    verts = data["bodies/vertices"]
    tuple_fields = {f.name for f in dataclasses.fields(Body) if isinstance(f.default, tuple)}
    bodies = []
    for k in range(count):
        kw = {"vertices": verts[starts[k]:starts[k + 1]]}
        for f in dataclasses.fields(Body):
            if f.name == "vertices":
                continue
            arr = data[f"bodies/{f.name}"]
            value = arr[k]
            if arr.ndim > 1:
                value = tuple(value.tolist()) if f.name in tuple_fields else np.array(value)
            elif arr.dtype.kind == "U":
                value = str(value)
            elif arr.dtype.kind == "b":
                value = bool(value)
            elif arr.dtype.kind == "i":
                value = int(value)
            else:
                value = float(value)
            kw[f.name] = value
        bodies.append(Body(**kw))
    return bodies


def _pack_law(law: ContactLaw, out: dict) -> None:
    param_fields = [f.name for f in dataclasses.fields(ContactParams)]
    out["law/param_fields"] = np.array(param_fields)
    options = {}
    for f in dataclasses.fields(ContactLaw):
        value = getattr(law, f.name)
        if isinstance(value, ContactParams):
            out[f"law/{f.name}"] = np.array([getattr(value, p) for p in param_fields], np.float64)
        else:
            options[f.name] = value
    out["law/options"] = np.array(json.dumps(options, sort_keys=True))


def _unpack_law(data: dict) -> ContactLaw | None:
    if "law/options" not in data:
        return None
    param_fields = [str(x) for x in data["law/param_fields"]]
    kw = json.loads(str(data["law/options"]))
    for f in dataclasses.fields(ContactLaw):
        key = f"law/{f.name}"
        if key in data:
            kw[f.name] = ContactParams(**{p: float(v) for p, v in zip(param_fields, data[key])})
    return ContactLaw(**kw)


def save_state(path, state: State, *, law: ContactLaw | None = None, metadata: dict | None = None) -> Path:
    """Write a state (and optionally its contact law) to a ``.npz`` file, atomically.

    Parameters
    ----------
    path : str or Path
        Output file; ``.npz`` is appended if it has no suffix.
    state : dem.model.State
        The state to save (not modified).
    law : dem.model.ContactLaw, optional
        Contact law to store alongside.
    metadata : dict, optional
        JSON-serialisable extra information (e.g. provenance).

    Returns
    -------
    Path
        The file written.
    """
    if not isinstance(state, State):
        raise DEMError(f"save_state needs a dem.model.State, got {type(state).__name__}")
    path = Path(path)
    if path.suffix == "":
        path = path.with_suffix(".npz")
    out: dict[str, np.ndarray] = {
        _META + "format": np.array(STATE_FORMAT),
        _META + "format_version": np.array(STATE_FORMAT_VERSION, np.int64),
        _META + "fields/discs": _field_names(Discs),
        _META + "fields/body": _field_names(Body),
        _META + "fields/contacts": _field_names(Contacts),
        _META + "fields/energy": _field_names(EnergyLedger),
    }
    for f in dataclasses.fields(Discs):
        out[f"discs/{f.name}"] = np.ascontiguousarray(getattr(state.discs, f.name))
    for f in dataclasses.fields(Contacts):
        out[f"contacts/{f.name}"] = np.ascontiguousarray(getattr(state.contacts, f.name))
    _pack_bodies(state.bodies, out)
    out["state/time"] = np.array(float(state.time), np.float64)
    out["state/step"] = np.array(int(state.step), np.int64)
    none_fields = []
    for f in dataclasses.fields(EnergyLedger):
        value = getattr(state.energy, f.name)
        if value is None:
            none_fields.append(f.name)
        else:
            out[f"energy/{f.name}"] = np.array(float(value), np.float64)
    out["energy/none_fields"] = np.array(none_fields, dtype=str) if none_fields else np.zeros(0, dtype="<U1")
    # numbers the engine keeps on the ledger beyond its declared fields (e.g. the initial
    # potential energy it measures gravity work from) are part of the state too
    declared = {f.name for f in dataclasses.fields(EnergyLedger)}
    for name, value in sorted(vars(state.energy).items()):
        if name in declared:
            continue
        if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
            raise DEMError(f"EnergyLedger.{name} of type {type(value).__name__} cannot be saved in a state file")
        out[f"energy/extra/{name}"] = np.array(float(value), np.float64)
    if law is not None:
        if not isinstance(law, ContactLaw):
            raise DEMError(f"law must be a dem.model.ContactLaw, got {type(law).__name__}")
        _pack_law(law, out)
    try:
        out[_META + "user"] = np.array(json.dumps(metadata or {}, sort_keys=True))
    except (TypeError, ValueError) as exc:
        raise DEMError(f"metadata must be JSON-serialisable: {exc}") from None
    for key, arr in out.items():
        if arr.dtype.hasobject:
            raise DEMError(f"state entry {key!r} would need pickle; store numbers or strings only")
    out[_META + "checksum"] = np.array(_checksum(out))

    def write(tmp: Path) -> None:
        buf = io_module.BytesIO()
        np.savez_compressed(buf, **out)
        with open(tmp, "wb") as fh:
            fh.write(_with_digest(buf.getvalue()))

    atomic_write(path, write)
    return path


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise DEMError(f"state file {path} does not exist")
    raw = path.read_bytes()
    if not raw.startswith(b"PK\x03\x04"):
        raise DEMError(f"{path} is not a rodshear state file (not an .npz archive)")
    n_tag = len(_DIGEST_TAG) + 64
    tail = raw[-n_tag:]
    if len(raw) < n_tag + 22 or not tail.startswith(_DIGEST_TAG):
        raise DEMError(f"{path} is not a rodshear state file (no rodshear checksum: written by other "
                       "software, edited, or truncated)")
    if hashlib.sha256(_without_comment(raw, n_tag)).hexdigest().encode() != tail[len(_DIGEST_TAG):]:
        raise DEMError(f"{path} is corrupted (file checksum mismatch); re-create it from its run or an "
                       "earlier checkpoint")
    try:
        with np.load(io_module.BytesIO(raw), allow_pickle=False) as npz:
            return {key: npz[key] for key in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zipfile.LargeZipFile) as exc:
        raise DEMError(f"{path} is not a readable rodshear state file ({exc})") from None


def _without_comment(raw: bytes, n_comment: int) -> bytes:
    """The archive as it was before the digest comment was added (comment length 0)."""
    body = raw[:-n_comment]
    return body[:-2] + b"\x00\x00"


def _with_digest(zip_bytes: bytes) -> bytes:
    """Append a SHA-256 of the whole archive as its zip comment (valid zip, checkable bytes)."""
    if zip_bytes[-22:-18] != b"PK\x05\x06" or zip_bytes[-2:] != b"\x00\x00":
        raise DEMError("internal: unexpected zip layout from numpy.savez; cannot add the checksum")
    comment = _DIGEST_TAG + hashlib.sha256(zip_bytes).hexdigest().encode()
    return zip_bytes[:-2] + len(comment).to_bytes(2, "little") + comment


def read_state_file(path) -> LoadedState:
    """Read a state file written by :func:`save_state`, checking format, version and checksum.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    LoadedState
        The state, the contact law (or None) and the metadata.

    Raises
    ------
    DEMError
        Not a rodshear state file, another format version or model layout, checksum
        mismatch (corrupted), or truncated.
    """
    path = Path(path)
    data = _read_npz(path)
    fmt = data.get(_META + "format")
    if fmt is None or fmt.dtype.kind != "U" or str(fmt) != STATE_FORMAT:
        raise DEMError(f"{path} is not a rodshear state file (no '{STATE_FORMAT}' format tag)")
    version = int(data.get(_META + "format_version", -1))
    if version != STATE_FORMAT_VERSION:
        raise DEMError(f"{path} is a state file of format version {version}; this rodshear reads version "
                       f"{STATE_FORMAT_VERSION}: re-create it with a matching rodshear")
    stored = str(data.get(_META + "checksum", ""))
    if stored != _checksum(data):
        raise DEMError(f"{path} is corrupted (checksum mismatch); re-create it from its run or an earlier checkpoint")
    for cls, key in ((Discs, "discs"), (Body, "body"), (Contacts, "contacts"), (EnergyLedger, "energy")):
        if list(data[_META + f"fields/{key}"]) != list(_field_names(cls)):
            raise DEMError(f"{path} was written by a rodshear with another {cls.__name__} layout; "
                           "re-create it with a matching rodshear")
    try:
        discs = Discs(**{f.name: data[f"discs/{f.name}"] for f in dataclasses.fields(Discs)})
        contacts = Contacts(**{f.name: data[f"contacts/{f.name}"] for f in dataclasses.fields(Contacts)})
        bodies = _unpack_bodies(data)
        none_fields = {str(x) for x in data["energy/none_fields"]}
        energy = EnergyLedger(**{
            f.name: (None if f.name in none_fields else float(data[f"energy/{f.name}"]))
            for f in dataclasses.fields(EnergyLedger)
        })
        for key in sorted(data):
            if key.startswith("energy/extra/"):
                setattr(energy, key[len("energy/extra/"):], float(data[key]))
        state = State(discs=discs, bodies=bodies, contacts=contacts, time=float(data["state/time"]),
                      step=int(data["state/step"]), energy=energy)
        law = _unpack_law(data)
        metadata = json.loads(str(data[_META + "user"]))
    except KeyError as exc:
        raise DEMError(f"{path} lacks the entry {exc} of a state file; re-create it") from None
    return LoadedState(state=state, law=law, metadata=metadata)


def load_state(path) -> State:
    """Read the :class:`dem.model.State` of a state file (see :func:`read_state_file`)."""
    return read_state_file(path).state


# --------------------------------------------------------------------------------------
# VTK snapshots
# --------------------------------------------------------------------------------------
def _xyz(xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([xy, np.zeros(len(xy))])


def _closest_point(body: Body, kind: int, feature: int, p: np.ndarray) -> np.ndarray:
    w = body.world_vertices()
    if kind == KIND_DISC_CORNER:
        return w[feature % len(w)]
    a, b = w[feature % len(w)], w[(feature + 1) % len(w)]
    e = b - a
    l2 = float(e @ e)
    s = 0.0 if l2 == 0 else min(max(float((p - a) @ e) / l2, 0.0), 1.0)
    return a + s * e


def contact_lines(state: State) -> dict[str, np.ndarray]:
    """End points of the stored contact-history entries, for drawing.

    Parameters
    ----------
    state : dem.model.State

    Returns
    -------
    dict
        ``"start"`` and ``"end"`` (ndarray of shape (C, 2), m): disc centre i to disc
        centre j, or to the closest point of the wall feature; plus ``"kind"``, ``"i"``,
        ``"j"`` (the other disc, or the body), ``"shear"``, ``"delta0"`` of
        :class:`dem.model.Contacts`.
    """
    c = state.contacts
    xy = state.discs.xy
    start = xy[c.i] if c.n else np.zeros((0, 2))
    end = np.zeros((c.n, 2))
    for k in range(c.n):
        if c.kind[k] == KIND_DISC_DISC:
            end[k] = xy[c.j[k]]
        elif c.kind[k] in (KIND_DISC_EDGE, KIND_DISC_CORNER):
            end[k] = _closest_point(state.bodies[c.j[k]], int(c.kind[k]), int(c.feature[k]), xy[c.i[k]])
        else:
            raise DEMError(f"contact {k} has unknown kind {c.kind[k]}")
    return {"start": np.asarray(start, float), "end": end, "kind": c.kind.copy(), "i": c.i.astype(np.int64),
            "j": c.j.astype(np.int64), "shear": c.shear.copy(), "delta0": c.delta0.copy()}


def _forces_to_lines(state: State, forces) -> dict[str, np.ndarray]:
    """Normalise a contact-force table (mapping or object) to line data."""
    def get(name, *alts):
        for key in (name, *alts):
            if isinstance(forces, dict) and key in forces:
                return np.asarray(forces[key])
            if not isinstance(forces, dict) and hasattr(forces, key):
                return np.asarray(getattr(forces, key))
        return None

    kind, i, j = get("kind"), get("i"), get("j")
    point = get("point", "xy", "contact_xy", "point_xy")
    normal = get("normal", "n")
    fn, ft = get("fn"), get("ft")
    if i is None or fn is None or ft is None or normal is None:
        raise DEMError("contact forces need at least i, normal (C, 2), fn and ft (N/m)")
    c = len(i)
    kind = np.zeros(c, np.int64) if kind is None else kind.astype(np.int64)
    xy = state.discs.xy
    start = xy[i.astype(np.int64)]
    end = np.empty((c, 2))
    dd = kind == KIND_DISC_DISC
    if j is not None:
        end[dd] = xy[j[dd].astype(np.int64)]
    elif np.any(dd):
        raise DEMError("disc-disc contact forces need j")
    if np.any(~dd):
        if point is None:
            raise DEMError("disc-wall contact forces need the contact point (C, 2), m")
        end[~dd] = np.asarray(point, float).reshape(-1, 2)[~dd]
    normal = np.asarray(normal, float).reshape(-1, 2)
    tangent = np.column_stack([-normal[:, 1], normal[:, 0]])
    fvec = fn[:, None] * normal + ft[:, None] * tangent
    other = np.full(c, -1, np.int64) if j is None else j.astype(np.int64)
    return {"start": start, "end": end, "kind": kind, "i": i.astype(np.int64), "j": other, "fn": np.asarray(fn, float),
            "ft": np.asarray(ft, float), "force": fvec, "force_magnitude": np.hypot(fvec[:, 0], fvec[:, 1])}


def _write_mesh(path: Path, mesh: meshio.Mesh) -> None:
    atomic_write(path, lambda tmp: meshio.write(tmp, mesh, file_format="vtu"))


def _particles_mesh(state: State) -> meshio.Mesh:
    d = state.discs
    n = d.n
    return meshio.Mesh(
        _xyz(d.xy),
        [("vertex", np.arange(n, dtype=np.int64)[:, None])] if n else [],
        point_data={
            "radius": d.r.copy(), "velocity": _xyz(d.v), "rotation": d.theta.copy(), "omega": d.omega.copy(),
            "mass": d.mass.copy(), "group": d.group.astype(np.int64), "id": d.ids.astype(np.int64),
            "fixed": d.fixed.astype(np.int64),
        },
    )


def _contacts_mesh(lines: dict[str, np.ndarray]) -> meshio.Mesh:
    c = len(lines["start"])
    points = np.concatenate([_xyz(lines["start"]), _xyz(lines["end"])])
    cells = [("line", np.column_stack([np.arange(c), np.arange(c) + c]).astype(np.int64))] if c else []
    cell_data = {}
    if c:
        for key, value in lines.items():
            if key in ("start", "end"):
                continue
            value = np.asarray(value)
            if value.ndim == 2 and value.shape[1] == 2:
                value = _xyz(value)
            cell_data[key] = [value]
    return meshio.Mesh(points, cells, cell_data=cell_data)


def _bodies_mesh(state: State) -> meshio.Mesh:
    points, cells, body_idx, motion, vel = [], [], [], [], []
    offset = 0
    for k, b in enumerate(state.bodies):
        w = b.world_vertices()
        m = len(w)
        points.append(_xyz(w))
        if b.closed:
            block = ("polygon", (offset + np.arange(m, dtype=np.int64))[None, :])
        else:
            block = ("line", np.column_stack([np.arange(m - 1), np.arange(1, m)]).astype(np.int64) + offset)
        ncell = len(block[1])
        cells.append(block)
        body_idx.append(np.full(ncell, k, np.int64))
        motion.append(np.full(ncell, MOTION_CODES[b.motion], np.int64))
        vel.append(np.tile([b.velocity[0], b.velocity[1], 0.0], (ncell, 1)))
        offset += m
    pts = np.concatenate(points) if points else np.zeros((0, 3))
    cell_data = {"body": body_idx, "motion": motion, "velocity": vel} if cells else {}
    return meshio.Mesh(pts, cells, cell_data=cell_data)


def write_vtk_snapshot(folder, state: State, *, name: str = "dem", index: int = 0,
                       forces=None) -> dict[str, Path]:
    """Write one snapshot (particles, contacts, bodies) as ``.vtu`` files.

    Parameters
    ----------
    folder : str or Path
        Existing output folder.
    state : dem.model.State
    name : str
        File name prefix.
    index : int
        Snapshot number used in the file names (zero-padded to 6 digits).
    forces : mapping or object, optional
        Contact forces of the snapshot: ``i`` (C,), ``j`` (C,) for disc-disc, ``kind``
        (C,) (:data:`dem.model.KIND_DISC_DISC` ...), ``normal`` (C, 2) (unit normal on
        disc i), ``fn``, ``ft`` (C,) (N/m, along n and t = perp(n)), and ``point``
        (C, 2) (m) for disc-wall contacts. Without it the stored contact-history
        entries are drawn (with ``shear`` and ``delta0``).

    Returns
    -------
    dict
        ``{"particles": Path, "contacts": Path, "bodies": Path}``.
    """
    folder = Path(folder)
    lines = contact_lines(state) if forces is None else _forces_to_lines(state, forces)
    out = {
        "particles": folder / f"{name}_particles_{index:06d}.vtu",
        "contacts": folder / f"{name}_contacts_{index:06d}.vtu",
        "bodies": folder / f"{name}_bodies_{index:06d}.vtu",
    }
    _write_mesh(out["particles"], _particles_mesh(state))
    _write_mesh(out["contacts"], _contacts_mesh(lines))
    _write_mesh(out["bodies"], _bodies_mesh(state))
    return out


def write_pvd(path, entries) -> Path:
    """Write a ParaView ``.pvd`` time-series index, atomically.

    Parameters
    ----------
    path : str or Path
        The ``.pvd`` file.
    entries : iterable of (float, str or Path)
        (time in s, data file); files are stored relative to the ``.pvd``'s folder.

    Returns
    -------
    Path
    """
    path = Path(path)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, file in entries:
        t = float(t)
        if not math.isfinite(t):
            raise DEMError(f"snapshot time must be finite, got {t}")
        rel = os.path.relpath(Path(file), path.parent if str(path.parent) else ".")
        ET.SubElement(coll, "DataSet", timestep=repr(t), group="", part="0", file=Path(rel).as_posix())
    tree = ET.ElementTree(root)
    atomic_write(path, lambda tmp: tree.write(tmp, encoding="utf-8", xml_declaration=True))
    return path


class VTKSeries:
    """A ParaView time series of snapshots in one folder.

    Parameters
    ----------
    folder : str or Path
        Output folder (created if missing).
    name : str
        Prefix of every file (``<name>_particles.pvd`` etc.).

    Examples
    --------
    >>> series = VTKSeries(out_dir, name="shear")          # doctest: +SKIP
    >>> series.write(state)                                 # doctest: +SKIP
    """

    KINDS = ("particles", "contacts", "bodies")

    def __init__(self, folder, name: str = "dem"):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.name = str(name)
        self.entries: dict[str, list[tuple[float, Path]]] = {k: [] for k in self.KINDS}

    @property
    def pvd_paths(self) -> dict[str, Path]:
        """The three ``.pvd`` index files."""
        return {k: self.folder / f"{self.name}_{k}.pvd" for k in self.KINDS}

    def write(self, state: State, *, time: float | None = None, forces=None) -> dict[str, Path]:
        """Append a snapshot and rewrite the indexes.

        Parameters
        ----------
        state : dem.model.State
        time : float, optional
            Snapshot time (s); default ``state.time``.
        forces : optional
            Contact forces, as for :func:`write_vtk_snapshot`.

        Returns
        -------
        dict
            The three ``.vtu`` files written.
        """
        index = len(self.entries["particles"])
        files = write_vtk_snapshot(self.folder, state, name=self.name, index=index, forces=forces)
        t = float(state.time if time is None else time)
        for kind, file in files.items():
            self.entries[kind].append((t, file))
            write_pvd(self.pvd_paths[kind], self.entries[kind])
        return files


# --------------------------------------------------------------------------------------
# Checkpoints: the latest state of a long run and the one before it
# --------------------------------------------------------------------------------------
def previous_checkpoint(path) -> Path:
    """Where the checkpoint before ``path`` is kept: ``name.prev.npz`` beside it."""
    path = Path(path)
    return path.with_name(path.name[: -len(".npz")] + ".prev.npz" if path.name.endswith(".npz")
                          else path.name + ".prev")


def save_checkpoint(path, state: State, *, law: ContactLaw | None = None, metadata: dict | None = None) -> Path:
    """Save a checkpoint, keeping the previous one (renamed to :func:`previous_checkpoint`).

    The rename comes first and the new file is written atomically, so at every instant one
    complete checkpoint exists.
    """
    path = Path(path)
    if path.exists():
        os.replace(path, previous_checkpoint(path))
    return save_state(path, state, law=law, metadata=metadata)


def load_checkpoint(path, accept=None, what: str = "the run") -> LoadedState | None:
    """The newest sound checkpoint of ``path`` and the one before it, or None.

    A damaged one (truncated, corrupted, another format version) is refused with a logged
    one-line message and deleted, and the previous one is tried, then none. ``accept(loaded)``
    may return a reason (str) to pass over a sound checkpoint (logged), or raise to refuse
    resuming at all.
    """
    candidates = [Path(path), previous_checkpoint(path)]
    for n, ck in enumerate(candidates):
        if not ck.exists():
            continue
        fallback = "the previous checkpoint" if n == 0 else f"the start of {what}"
        try:
            loaded = read_state_file(ck)
        except DEMError as exc:
            log.warning("refused checkpoint: %s; falling back to %s", exc, fallback)
            ck.unlink(missing_ok=True)
            continue
        reason = accept(loaded) if accept is not None else None
        if reason:
            log.warning("refused checkpoint %s: %s; falling back to %s", ck, reason, fallback)
            continue
        return loaded
    return None


def file_sha256(path) -> str:
    """SHA-256 of a file's content."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def state_digest(state: State) -> str:
    """SHA-256 of a state's discs, contacts and bodies: tells whether a checkpoint was taken
    from this very specimen (a checkpoint of another one must not be resumed)."""
    h = hashlib.sha256()
    for obj in (state.discs, state.contacts):
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            h.update(np.ascontiguousarray(getattr(obj, f.name)).tobytes())
    for b in state.bodies:
        h.update(b.name.encode())
        for a in (b.vertices, b.position, b.velocity, [b.angle, b.omega]):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def remove_checkpoints(path) -> None:
    """Delete a checkpoint and the one before it (a finished or restarted run)."""
    for ck in (Path(path), previous_checkpoint(path)):
        ck.unlink(missing_ok=True)
