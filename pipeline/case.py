"""Case configuration: the TOML schema, its documented defaults and ``--set`` overrides.

A case file has the sections ``[photos]``, ``[imaging]``, ``[apparatus]``,
``[material]``, ``[test]``, ``[settle]`` and ``[run]``.  Every key except the photo list
has a default, given in :data:`SCHEMA` with its unit in the name (``_m``, ``_Pa``,
``_deg``, ...).  Unknown keys are errors that name the nearest valid key; values of the
wrong type or out of range are errors that say what is allowed.

>>> cfg = load_config(None, overrides=["material.phi_mu_deg=8"])
>>> cfg["material"]["phi_mu_deg"]
8.0
"""

from __future__ import annotations

import copy
import difflib
import logging
import math
import re
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from pipeline.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Field:
    """One configuration key: default value, kind, admissible range and meaning."""

    default: Any
    kind: str  # "float", "int", "bool", "str", "floats", "float_or_floats", "table_list"
    doc: str
    optional: bool = False  # None allowed
    lo: float | None = None  # inclusive lower bound for numbers
    hi: float | None = None  # inclusive upper bound for numbers
    lo_open: bool = False  # lower bound excluded
    choices: tuple[str, ...] | None = None
    lengths: tuple[int, ...] | None = None  # admissible list lengths ("floats")
    word: str | None = None  # a word that may stand for the list ("floats"): "auto"
    example: str | None = None  # a value to show in an error ("floats")


def _f(default, doc, lo=None, hi=None, lo_open=False, optional=False):
    return Field(default, "float", doc, optional=optional, lo=lo, hi=hi, lo_open=lo_open)


SCHEMA: dict[str, dict[str, Field]] = {
    "photos": {
        "before": Field(None, "str", "photo the model is built from (path relative to the case folder)", optional=True),
        "during": Field([], "table_list", "photos during shearing: [[photos.during]] tables with `file` and `x_m`"),
    },
    "imaging": {
        "px_per_cm": _f(None, "image scale [px/cm]; None = measure from apparatus.width_m", lo=1.0, hi=1000.0, optional=True),
        "diameters_cm": Field([0.5, 0.9], "floats", "nominal rod diameters [cm] (the paper's 0.5 and 0.9 cm)", lo=0.01, hi=100.0),
        "free_sizes": Field(False, "bool", "detect rods of any size instead of snapping to diameters_cm"),
        "distortion": Field([0.0, 0.0], "floats", "radial lens coefficients k1, k2 (imaging.lens model; k1 < 0 = barrel), "
                            "or \"auto\": k1 that straightens the box's floor and walls in the photo before shearing "
                            "(imaging.calibrate.distortion_from_box; k2 = 0)", lo=-1.0, hi=1.0, lengths=(1, 2),
                            word="auto", example="[-0.02, 0]"),
        "roi_px": Field(None, "floats", "specimen region x0, y0, x1, y1 [px]; None = find the box interior", optional=True,
                        lengths=(4,)),
        "mirror": Field(False, "bool", "mirror every photo left-right as it is read, for photos in which the lower "
                        "half moves to the left (a camera behind the box, a box that shears leftwards); the tables, "
                        "model and figures then show the mirrored view, roi_px stays in the photo's own pixels"),
        "correct_camera_motion": Field(False, "bool", "measure the camera's own motion between photos on the parts "
                                       "beside the upper (fixed) half and remove it from the tracks"),
    },
    "apparatus": {
        "width_m": _f(0.20, "inner width of the shear box [m]", lo=0.0, hi=10.0, lo_open=True),
        "lower_depth_m": _f(0.05, "depth of the lower (moving) half [m]", lo=0.0, hi=10.0, lo_open=True),
        "upper_height_m": _f(None, "height of the upper half's walls [m]; None = specimen height + plate + margin", lo=0.0, hi=10.0, lo_open=True, optional=True),
        "gap_m": _f(0.0, "gap between the halves [m]; must stay below the smallest rod diameter", lo=0.0, hi=1.0),
        "plate_clearance_m": _f(0.001, "clearance between the loading plate and each side wall [m]", lo=0.0, hi=1.0, lo_open=True),
        "plate_thickness_m": _f(0.01, "thickness of the loading plate [m]", lo=0.0, hi=1.0, lo_open=True),
        "plate_density_kg_m3": _f(2700.0, "density of the loading plate [kg/m^3] (aluminium)", lo=0.0, hi=1e5),
        "wall_thickness_m": _f(0.01, "thickness of the box walls in the model [m]", lo=0.0, hi=1.0, lo_open=True),
    },
    "material": {
        "preset": Field("yamamoto_matsuoka", "str", "contact constants: the paper's Table 1 (for 0.5 / 0.9 cm aluminium "
                        "rods), or \"derived\" for other rods: the paper's derivations for the largest of "
                        "imaging.diameters_cm, the surcharge and the elastic keys below (dem.materials.derived_preset)",
                        choices=("yamamoto_matsuoka", "derived")),
        "young_modulus_Pa": _f(70.0e9, "rods' Young's modulus [Pa] (aluminium; the derived preset's k_n)", lo=1e6, hi=1e13),
        "poisson_ratio": _f(0.33, "rods' Poisson's ratio (aluminium; the derived preset's k_n)", lo=0.0, hi=0.5,
                            lo_open=True),
        "ks_kn_ratio": _f(1.0 / 30.0, "k_s / k_n of the derived preset (the paper's Table 1: 1/30)", lo=0.0, hi=10.0,
                          lo_open=True),
        "phi_mu_deg": Field(16.0, "float_or_floats", "interparticle friction angle [deg]; a list runs each (e.g. [16, 8])", lo=0.0, hi=89.0),
        "phi_uw_deg": _f(16.0, "rod-box friction angle [deg] (aluminium lining; the paper does not print its value)", lo=0.0, hi=89.0),
        "phi_plate_deg": _f(16.0, "rod-plate friction angle [deg]", lo=0.0, hi=89.0),
        "density_kg_m3": _f(2700.0, "rod density [kg/m^3] (aluminium)", lo=0.0, hi=1e5, lo_open=True),
        "use_measured_radius": Field(False, "bool", "model rods with their measured radius instead of the nominal class radius"),
    },
    "test": {
        "surcharge_Pa": _f(49.0e3, "surcharge on the loading plate [Pa] (0.5 kgf/cm^2)", lo=0.0, hi=1e8),
        "rate_m_per_s": _f(0.01, "shear rate of the lower half [m/s]", lo=0.0, hi=10.0, lo_open=True),
        "x_max_m": _f(0.01, "final shear displacement [m]", lo=0.0, hi=1.0, lo_open=True),
        "snapshots_m": Field([0.002, 0.004, 0.006], "floats", "shear displacements at which snapshots are written [m]", lo=0.0, hi=1.0),
        "record_every_m": _f(5.0e-5, "recording interval of shear displacement [m] (0.005 cm)", lo=0.0, hi=1.0, lo_open=True),
        "ramp_m": _f(2.0e-4, "shear displacement over which the rate is ramped up smoothly [m]", lo=0.0, hi=1.0),
        "dt_s": _f(None, "time step [s]; None = the engine's safe step", lo=0.0, hi=1.0, lo_open=True, optional=True),
    },
    "settle": {
        "unbalanced_ratio": _f(1.0e-4, "equilibrium: mean unbalanced force / mean contact force", lo=0.0, hi=1.0, lo_open=True),
        "max_time_s": _f(2.0, "simulated time allowed for settling [s]", lo=0.0, hi=1e4, lo_open=True),
        "surcharge_ramp_s": _f(0.02, "time over which the surcharge is ramped on [s]", lo=0.0, hi=1e3),
    },
    "run": {
        "seed": Field(0, "int", "seed of every random choice", lo=0, hi=2**63 - 1),
        "threads": Field(0, "int", "numba threads of each model run; 0 = the cores, shared among the runs that go "
                                   "in parallel", lo=0, hi=1024),
        "processes": Field(0, "int", "processes for the friction angles' model runs; 0 = one per angle, up to the cores",
                           lo=0, hi=1024),
    },
}


#: Keys each cached stage reads, the only configuration in its key (``rodshear run`` and the
#: sweep's sharing rule): a change to any other key leaves the stage's result standing.
#: Detection (pipeline.run_case._detect): the imaging settings it is given and the box width.
DETECT_KEYS = tuple(f"imaging.{k}" for k in ("px_per_cm", "diameters_cm", "free_sizes", "distortion", "roi_px",
                                             "mirror")) + ("apparatus.width_m",)
#: Tracking (pipeline.run_case._track): the photo list (files and their x_m), the photos'
#: reading, lens model, camera-motion correction and the lower half's depth (its shift and
#: scale checks); the rods come from detection's table, an input file.
TRACK_KEYS = ("photos.during", "imaging.mirror", "imaging.distortion", "imaging.correct_camera_motion",
              "apparatus.lower_depth_m")
#: Settling (pipeline.model_stages.run_settle): model radii, the box, the contact law,
#: surcharge and time step, the settling criteria; plus the seed and the threads (the order
#: in which forces are summed).
SETTLE_KEYS = (("imaging.diameters_cm", "imaging.free_sizes")
               + tuple(f"apparatus.{k}" for k in SCHEMA["apparatus"])
               + tuple(f"material.{k}" for k in SCHEMA["material"])
               + ("test.surcharge_Pa", "test.dt_s")
               + tuple(f"settle.{k}" for k in SCHEMA["settle"])
               + ("run.seed", "run.threads"))


def stage_settings(cfg: Mapping, keys: Iterable[str]) -> dict[str, Any]:
    """The values of ``keys`` (``section.key``) in ``cfg``: the configuration part of a stage's key."""
    out = {}
    for key in keys:
        section, _, name = key.partition(".")
        out[key] = cfg[section][name]
    return out


def defaults() -> dict[str, dict[str, Any]]:
    """The default configuration (a fresh nested dict)."""
    return {s: {k: copy.deepcopy(f.default) for k, f in keys.items()} for s, keys in SCHEMA.items()}


def _nearest(name: str, options: Iterable[str]) -> str:
    options = list(options)
    match = difflib.get_close_matches(name, options, n=1, cutoff=0.5)
    return f"; did you mean '{match[0]}'?" if match else f"; valid: {', '.join(sorted(options))}"


def _all_keys() -> list[str]:
    return [f"{s}.{k}" for s, keys in SCHEMA.items() for k in keys]


def _show(value: Any) -> str:
    """A value as the user wrote it in TOML (true, "text", [1, 2]), with its kind where that helps."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"the string {value!r}" if value else "an empty string"
    if isinstance(value, list):
        return f"the list {value!r}"
    if isinstance(value, Mapping):
        return f"the table {dict(value)!r}"
    return repr(value) if isinstance(value, (int, float)) else f"{value!s} ({type(value).__name__})"


#: a string of numbers with commas between them ("16,8", "0,004"), and a number with a unit ("1cm", "49 kPa")
_COMMA_NUMBERS = re.compile(r"\s*-?[\d.]+\s*(,\s*-?[\d.]+\s*)+")
_NUMBER_UNIT = re.compile(r"\s*-?[\d.]+(e-?\d+)?\s*[a-zA-Z%\u00b0]+\s*")


def _number_hint(value: Any) -> str:
    """What a string given for a number probably meant."""
    if not isinstance(value, str):
        return ""
    if _is_number(value):
        return " (write it without quotes)"
    if _COMMA_NUMBERS.fullmatch(value):
        return " (the decimal mark is a point, and a list is written in brackets: [16, 8])"
    if _NUMBER_UNIT.fullmatch(value):
        return " (give the bare number: the key's name ends in its unit, e.g. _m, _Pa, _deg)"
    return ""


def _check_number(where: str, value: Any, field: Field, integer: bool) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {_show(value)}{_number_hint(value)}")
    if integer and not float(value).is_integer():
        raise ConfigError(f"{where} must be a whole number, got {value!r}")
    value = int(value) if integer else float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    if field.lo is not None and (value < field.lo or (field.lo_open and value == field.lo)):
        rel = ">" if field.lo_open else ">="
        raise ConfigError(f"{where} = {value!r} is out of range: it must be {rel} {field.lo:g} ({field.doc})")
    if field.hi is not None and value > field.hi:
        raise ConfigError(f"{where} = {value!r} is out of range: it must be <= {field.hi:g} ({field.doc})")
    return value


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _coerce(where: str, value: Any, field: Field) -> Any:
    if isinstance(value, str) and value.strip().lower() == "auto":
        if field.word == "auto":
            return field.word
        if field.optional:
            return None  # an optional key's "auto": measured or chosen by the toolkit
    if value is None:
        if field.optional:
            return None
        raise ConfigError(f"{where} may not be empty ({field.doc})")
    kind = field.kind
    if kind == "float":
        return _check_number(where, value, field, integer=False)
    if kind == "int":
        return _check_number(where, value, field, integer=True)
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {_show(value)}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string in quotes, got {_show(value)}")
        if field.choices and value not in field.choices:
            raise ConfigError(f"{where} = {value!r} is not known{_nearest(value, field.choices)}")
        return value
    if kind in ("floats", "float_or_floats"):
        if kind == "float_or_floats" and not isinstance(value, list):
            return _check_number(where, value, field, integer=False)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and (not field.lengths or 1 in field.lengths):
            value = [value]  # one number for a list of one
        if not isinstance(value, list):
            hint = f" (write [{value.strip()}])" if isinstance(value, str) and _COMMA_NUMBERS.fullmatch(value) else ""
            example = field.example or "[0.5, 0.9]"
            alt = f' or "{field.word}"' if field.word else ""
            raise ConfigError(f"{where} must be a list of numbers in brackets, e.g. {example}{alt}, got {_show(value)}{hint}")
        if not value:
            raise ConfigError(f"{where} may not be an empty list ({field.doc})")
        if field.lengths and len(value) not in field.lengths:
            n = " or ".join(str(k) for k in field.lengths)
            raise ConfigError(f"{where} takes {n} numbers ({field.doc}), got {len(value)}")
        return [_check_number(f"{where}[{i}]", v, field, integer=False) for i, v in enumerate(value)]
    if kind == "table_list":
        return _coerce_photo_list(where, value)
    raise AssertionError(kind)  # pragma: no cover - schema error


def _coerce_photo_list(where: str, value: Any) -> list[dict[str, Any]]:
    if not isinstance(value, list):
        raise ConfigError(f"{where} must be a list of [[photos.during]] tables with `file` and `x_m`")
    out = []
    for i, item in enumerate(value):
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where}[{i}] must be a table with `file` and `x_m`, got {item!r}")
        unknown = set(item) - {"file", "x_m"}
        if unknown:
            name = sorted(unknown)[0]
            raise ConfigError(f"unknown key '{name}' in {where}[{i}]{_nearest(name, ['file', 'x_m'])}")
        if not isinstance(item.get("file"), str):
            raise ConfigError(f"{where}[{i}] needs `file = \"photo.jpg\"`")
        x = item.get("x_m")
        if isinstance(x, float) and math.isnan(x):  # as `rodshear init` leaves it
            raise ConfigError(f"{where}[{i}] ({item['file']}) has x_m = nan: fill in the shear displacement at which "
                              "the photo was taken, in metres, from the apparatus")
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0:
            raise ConfigError(f"{where}[{i}] needs `x_m`, the shear displacement in metres (>= 0), got {x!r}")
        out.append({"file": item["file"], "x_m": float(x)})
    return out


def _apply(cfg: dict, section: str, key: str, value: Any, origin: str) -> None:
    if section not in SCHEMA:
        raise ConfigError(f"unknown section [{section}] in {origin}{_nearest(section, SCHEMA)}")
    if key not in SCHEMA[section]:
        full = f"{section}.{key}"
        raise ConfigError(f"unknown key '{full}' in {origin}{_nearest(full, _all_keys())}")
    cfg[section][key] = _coerce(f"{section}.{key}", value, SCHEMA[section][key])


def parse_override(text: str) -> tuple[str, str, Any]:
    """Parse ``section.key=value`` (the value in TOML syntax; bare words are strings)."""
    name, sep, raw = text.partition("=")
    name = name.strip()
    if not sep or "." not in name:
        raise ConfigError(f"--set expects section.key=value (e.g. material.phi_mu_deg=8), got {text!r}")
    section, _, key = name.partition(".")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word such as a preset name
    if raw.lower() in ("none", "null"):
        value = None
    elif raw.lower() == "auto":
        value = "auto"  # None for an optional key (measured), the word itself where a key takes it
    return section, key, value


def load_config(path: str | Path | None = None, overrides: Iterable[str] | Mapping[str, Any] | None = None) -> dict:
    """Read a case file (or none) and apply overrides, validating every key.

    Parameters
    ----------
    path : str or Path or None
        TOML case file; None uses the defaults only.
    overrides : iterable of str or mapping, optional
        ``"section.key=value"`` strings (as given to ``--set``) or a mapping
        ``{"section.key": value}``; applied after the file.

    Returns
    -------
    dict
        Nested ``{section: {key: value}}`` with every key of :data:`SCHEMA` present.

    Raises
    ------
    pipeline.errors.ConfigError
        Missing or unreadable file, TOML syntax error, unknown key (with the nearest
        valid key), wrong type or out-of-range value.
    """
    cfg = defaults()
    if path is not None:
        path = Path(path)
        try:
            # "-sig": a byte-order mark (Windows editors write one) is not TOML, but no error either
            text = path.read_text(encoding="utf-8-sig")
        except FileNotFoundError:
            from imaging.io import near_names

            raise ConfigError(f"case file not found: {path}{near_names(path)}") from None
        except UnicodeDecodeError as exc:
            line = path.read_bytes()[:exc.start].count(b"\n") + 1
            raise ConfigError(f"{path} is not UTF-8 text (line {line} holds byte 0x{exc.object[exc.start]:02x}, "
                              "e.g. a degree sign saved as Latin-1); save the file as UTF-8") from None
        except OSError as exc:
            raise ConfigError(f"cannot read case file {path}: {exc}") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path} is not valid TOML: {exc}") from None
        for section, table in data.items():
            if not isinstance(table, Mapping):
                hint = (f": write [{section}] on a line of its own and its keys below it" if section in SCHEMA
                        else _nearest(section, SCHEMA))
                raise ConfigError(f"'{section}' in {path} must be a [section] table{hint}")
            for key, value in table.items():
                _apply(cfg, section, key, value, str(path))
    if overrides:
        if isinstance(overrides, Mapping):
            for name, value in overrides.items():
                section, _, key = str(name).partition(".")
                _apply(cfg, section, key, value, "overrides")
        else:
            for text in overrides:
                section, key, value = parse_override(text)
                _apply(cfg, section, key, value, "--set")
    _check_consistency(cfg)
    return cfg


def _check_consistency(cfg: dict) -> None:
    app, img = cfg["apparatus"], cfg["imaging"]
    d_min_m = min(img["diameters_cm"]) / 100.0
    if app["gap_m"] >= d_min_m:
        raise ConfigError(
            f"apparatus.gap_m = {app['gap_m']:g} m is as wide as the smallest rod ({d_min_m:g} m): rods would fall through; use a smaller gap"
        )
    if 2 * app["plate_clearance_m"] >= app["width_m"]:
        raise ConfigError("apparatus.plate_clearance_m leaves no loading plate inside the box; use a smaller clearance")
    if cfg["test"]["record_every_m"] > cfg["test"]["x_max_m"]:
        raise ConfigError("test.record_every_m is larger than test.x_max_m: nothing would be recorded; use a smaller interval")
    # a shear of half the box's width leaves the halves overlapping by half: no direct
    # shear test goes so far (they end at 10-20 % of it); a value so large is a unit slip
    half = 0.5 * app["width_m"]
    shifts = [("test.x_max_m", cfg["test"]["x_max_m"])]
    shifts += [(f"photos.during[{i}].x_m", p["x_m"]) for i, p in enumerate(cfg["photos"]["during"])]
    for name, x in shifts:
        if x >= half:
            raise ConfigError(f"{name} = {x:g} m is half the box's width ({app['width_m'] * 100:g} cm) or more: "
                              f"it is in metres ({x:g} cm would be {x / 100:g}); give the shear displacement in metres")


def case_path(case_dir, name: str, what: str = "file") -> Path:
    """The path of a file that a case file names: relative to the case folder and inside it.

    Photos (and any other file a case names) are read from inside the case folder only:
    ``..`` that climbs out of it, an absolute path elsewhere, or a symbolic link leading
    out are refused, so a case folder handed over by someone else reads nothing else.

    Parameters
    ----------
    case_dir : str or Path
        The case folder.
    name : str
        The name as written in ``case.toml``.
    what : str
        What the file is, for the message.

    Returns
    -------
    Path
        ``case_dir / name`` (not resolved).

    Raises
    ------
    pipeline.errors.ConfigError
        The name leads outside the case folder.
    """
    case = Path(case_dir)
    root = case.resolve()
    target = (case / name).resolve()
    if target == root or root not in target.parents:
        raise ConfigError(f"{what} {name!r} lies outside the case folder {case}; put it inside the folder and "
                          "name it relative to it")
    return case / name


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not on Linux
        return max(1, os.cpu_count() or 1)


def resolve_threads(cfg: Mapping, parallel_runs: int = 1) -> dict:
    """A copy of ``cfg`` with ``run.threads`` = 0 ("auto") replaced by a thread count.

    Auto gives each of ``parallel_runs`` simultaneous model runs an equal share of the
    cores (at least one). A count that gives the simultaneous runs more threads than cores
    is kept (the user asked for it, and results depend on it) with a warning: such runs go
    several times slower. The engine may still use fewer (about 200 discs per thread
    at least). The resolved count is what run records and stage keys carry: the same
    input and thread count give the same numbers.
    """
    out = copy.deepcopy(dict(cfg))
    runs = max(1, int(parallel_runs))
    if int(out["run"]["threads"]) == 0:
        out["run"] = dict(out["run"], threads=max(1, usable_cores() // runs))
    threads, cores = int(out["run"]["threads"]), usable_cores()
    if runs > 1 and threads > 1 and threads * runs > cores:
        # the threads of a run meet at a spinning barrier twice per step: without a core of
        # its own each, a thread waits for one that is not running (README, Status). One run
        # alone cannot ask for too many: the engine uses at most one thread per core.
        log.warning("run.threads = %d in each of %d model runs at once asks for %d threads on %d cores: a run's "
                    "threads wait for each other at every step, so the runs go several times slower (6x on the "
                    "sample case); set run.threads = 0 to share the cores, or run.processes = 1",
                    threads, runs, threads * runs, cores)
    return out


def photo_roi(imaging: Mapping, width_px: int):
    """``imaging.roi_px`` (given on the photo as stored) in the photo as read, which
    ``imaging.mirror`` mirrors left-right; ``imaging`` is the config's [imaging] table."""
    if not imaging.get("mirror"):
        return imaging["roi_px"]
    from imaging.io import mirror_roi

    return mirror_roi(imaging["roi_px"], width_px)


def detect_options(imaging: Mapping, box_width_m: float, width_px: int) -> dict:
    """The keyword arguments of :func:`imaging.detect.detect` for a photo ``width_px`` wide
    as read, from an [imaging] table (or one like it) and the box's inner width [m]."""
    return {"px_per_cm": imaging["px_per_cm"], "diameters_cm": imaging["diameters_cm"],
            "free_sizes": imaging["free_sizes"], "distortion": imaging["distortion"],
            "roi_px": photo_roi(imaging, width_px), "box_width_m": box_width_m}


def table_lens(imaging: Mapping):
    """The lens coefficients to read a particle table with, from an [imaging] table: the
    given ones, or None for ``distortion = "auto"`` (the table's own, as its detection found
    them: :func:`imaging.track.particles_lens`)."""
    k = imaging["distortion"]
    return None if isinstance(k, str) else list(k)[:2]


def track_settings(cfg: Mapping, particles) -> dict[str, Any]:
    """The configuration part of the tracking stage's key: :data:`TRACK_KEYS`, and with
    ``distortion = "auto"`` the lens the particle table was detected with (its summary)."""
    out = stage_settings(cfg, TRACK_KEYS)
    if table_lens(cfg["imaging"]) is None:
        from imaging.track import particles_lens

        out["lens of the particle table"] = list(particles_lens(particles))
    return out


def friction_angles(cfg: Mapping) -> list[float]:
    """The interparticle friction angle(s) to run, as a list [deg]."""
    phi = cfg["material"]["phi_mu_deg"]
    return [float(p) for p in phi] if isinstance(phi, list) else [float(phi)]


def describe() -> str:
    """A text table of every key, its default and its meaning (for ``--help`` and docs)."""
    lines = []
    for section, keys in SCHEMA.items():
        lines.append(f"[{section}]")
        for key, field in keys.items():
            lines.append(f"  {key} = {field.default!r}  # {field.doc}")
    return "\n".join(lines)

