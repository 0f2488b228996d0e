"""Tests of dem.io: exact state round trip, refusal of bad files, VTK snapshots."""

from __future__ import annotations

import dataclasses
import types
import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from dem import io
from dem.errors import DEMError
from dem.model import (
    DISC_PLATE,
    KIND_DISC_CORNER,
    KIND_DISC_DISC,
    KIND_DISC_EDGE,
    Body,
    ContactLaw,
    ContactParams,
    Contacts,
    Discs,
    EnergyLedger,
    State,
)


def _state(seed: int = 7, initial_mechanical=None) -> State:
    rng = np.random.default_rng(seed)
    n = 12
    discs = Discs.from_radii(
        rng.uniform(0.0, 0.1, (n, 2)), rng.uniform(0.002, 0.0045, n), density=2700.0,
        v=rng.normal(size=(n, 2)), theta=rng.normal(size=n), omega=rng.normal(size=n),
        group=rng.integers(0, 2, n), fixed=rng.random(n) < 0.2, ids=rng.permutation(n) + 100,
    )
    plate = Body.from_world([[0.0, 0.1], [0.1, 0.1], [0.1, 0.12], [0.0, 0.12]], motion="free", density=2700.0,
                            name="plate", contact_type=DISC_PLATE, force=[0.0, -4900.0],
                            velocity=rng.normal(size=2), omega=0.1, dof=(False, True, True))
    lower = Body(np.array([[0.0, 0.05], [0.0, 0.0], [0.1, 0.0], [0.1, 0.05]]), closed=False, name="lower_box",
                 motion="prescribed", velocity=[1e-4, 0.0], angle=float(rng.normal()) * 1e-3, gravity=False)
    contacts = Contacts(
        kind=[KIND_DISC_DISC, KIND_DISC_DISC, KIND_DISC_EDGE, KIND_DISC_CORNER],
        i=[0, 5, 2, 3], j=[4, 1, 1, 0], feature=[-1, -1, 1, 2],
        shear=rng.normal(size=4) * 1e-6, delta0=rng.uniform(0, 1e-5, 4),
    )
    energy = EnergyLedger(work_external=float(rng.normal()), dissipated_viscous=float(rng.random()),
                          dissipated_friction=float(rng.random()), initial_mechanical=initial_mechanical,
                          gravity_work=float(rng.normal()))
    return State(discs, [plate, lower], contacts, time=float(rng.random()) * 1e-2, step=123456, energy=energy)


def _assert_same(a, b, where="state"):
    """Bitwise equality of two model objects, field by field."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b), where
        for f in dataclasses.fields(a):
            _assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, list):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{k}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, where
        assert a.tobytes() == b.tobytes(), where
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), f"{where}: {a!r} != {b!r}"


def test_state_round_trip_is_bitwise_exact(tmp_path):
    state = _state(initial_mechanical=0.123456789)
    state.contacts.shear[1] = np.nextafter(1e-6, 2.0)          # a value that text would lose
    law = ContactLaw(ContactParams.from_angle(9e9, 3e8, 7.9e4, 1.4e4, 16.0),
                     disc_box=ContactParams.from_angle(9e9, 3e8, 7.9e4, 1.4e4, 11.0),
                     friction_normal="elastic", sliding_dashpot="off", wall_torque_arm="contact")
    path = io.save_state(tmp_path / "s.npz", state, law=law, metadata={"case": "No. 1", "seed": 3})
    loaded = io.read_state_file(path)
    _assert_same(state, loaded.state)
    _assert_same(law, loaded.law, "law")
    assert loaded.metadata == {"case": "No. 1", "seed": 3}
    # the original is untouched and a second round trip is identical too
    io.save_state(tmp_path / "t", loaded.state)
    _assert_same(state, io.load_state(tmp_path / "t.npz"))
    assert io.read_state_file(tmp_path / "t.npz").law is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz", "t.npz"]   # no temp files


def test_none_in_energy_ledger_survives(tmp_path):
    state = _state(initial_mechanical=None)
    io.save_state(tmp_path / "s.npz", state)
    assert io.load_state(tmp_path / "s.npz").energy.initial_mechanical is None


def test_extra_numbers_on_the_energy_ledger_survive(tmp_path):
    # the engine keeps e.g. the initial potential energy on the ledger object
    state = _state(initial_mechanical=1.5)
    state.energy.initial_potential = -0.123456789012345678
    io.save_state(tmp_path / "s.npz", state)
    assert io.load_state(tmp_path / "s.npz").energy.initial_potential == state.energy.initial_potential


def test_state_without_bodies_or_contacts(tmp_path):
    state = State(Discs.from_radii([[0.0, 0.0]], [0.003]))
    io.save_state(tmp_path / "s.npz", state)
    _assert_same(state, io.load_state(tmp_path / "s.npz"))


def _saved(tmp_path) -> bytes:
    path = io.save_state(tmp_path / "s.npz", _state())
    return path.read_bytes()


def test_refuses_flipped_byte(tmp_path):
    raw = bytearray(_saved(tmp_path))
    bad = tmp_path / "bad.npz"
    rng = np.random.default_rng(11)
    positions = list(rng.integers(0, len(raw), 40)) + [0, 40, len(raw) - 1, len(raw) - 60]
    for pos in positions:
        mutated = raw.copy()
        mutated[pos] ^= 0xFF
        bad.write_bytes(bytes(mutated))
        with pytest.raises(DEMError):
            io.load_state(bad)


def test_refuses_truncated_file(tmp_path):
    raw = _saved(tmp_path)
    bad = tmp_path / "cut.npz"
    for keep in (0, 10, len(raw) // 2, len(raw) - 5):
        bad.write_bytes(raw[:keep])
        with pytest.raises(DEMError):
            io.load_state(bad)


def test_refuses_consistently_rewritten_but_altered_file(tmp_path):
    path = io.save_state(tmp_path / "s.npz", _state())
    with np.load(path, allow_pickle=False) as npz:
        data = {k: npz[k] for k in npz.files}
    data["contacts/delta0"] = data["contacts/delta0"].copy()
    data["contacts/delta0"][0] += 1e-9                          # zip CRCs are fine, content is not
    np.savez(tmp_path / "edited.npz", **data)
    with pytest.raises(DEMError, match="checksum"):
        io.load_state(tmp_path / "edited.npz")


def test_refuses_foreign_files(tmp_path):
    np.savez(tmp_path / "other.npz", xy=np.zeros((3, 2)))
    with pytest.raises(DEMError, match="not a rodshear state file"):
        io.load_state(tmp_path / "other.npz")
    np.save(tmp_path / "bare.npy", np.zeros(3))
    with pytest.raises(DEMError):
        io.load_state(tmp_path / "bare.npy")
    (tmp_path / "text.npz").write_text("particles.csv, not a state\n")
    with pytest.raises(DEMError):
        io.load_state(tmp_path / "text.npz")
    with pytest.raises(DEMError, match="does not exist"):
        io.load_state(tmp_path / "missing.npz")


def test_refuses_other_format_version(tmp_path, monkeypatch):
    monkeypatch.setattr(io, "STATE_FORMAT_VERSION", 99)
    io.save_state(tmp_path / "future.npz", _state())
    monkeypatch.undo()
    with pytest.raises(DEMError, match="format version 99"):
        io.load_state(tmp_path / "future.npz")


def test_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = io.save_state(tmp_path / "s.npz", _state(seed=1))
    before = path.read_bytes()

    def broken(fh, **arrays):
        fh.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError):
        io.save_state(path, _state(seed=2))
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(DEMError, match="JSON"):
        io.save_state(tmp_path / "s.npz", _state(), metadata={"f": object()})


# --------------------------------------------------------------------------------------
# VTK
# --------------------------------------------------------------------------------------
def test_contact_lines_end_on_the_wall_feature():
    discs = Discs.from_radii([[0.5, 0.1], [1.2, 0.1]], [0.11, 0.2])
    wall = Body(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]]), closed=False)
    state = State(discs, [wall], Contacts(kind=[KIND_DISC_EDGE, KIND_DISC_CORNER], i=[0, 1], j=[0, 0],
                                          feature=[0, 1], shear=[0.0, 0.0], delta0=[0.0, 0.0]))
    lines = io.contact_lines(state)
    np.testing.assert_allclose(lines["end"], [[0.5, 0.0], [1.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(lines["start"], discs.xy)


def test_vtk_series_is_readable_by_meshio(tmp_path):
    state = _state()
    forces = {
        "kind": np.array([KIND_DISC_DISC, KIND_DISC_DISC, KIND_DISC_EDGE]),
        "i": np.array([0, 1, 2]), "j": np.array([4, 5, 1]),
        "normal": np.array([[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]]),
        "fn": np.array([10.0, 20.0, 5.0]), "ft": np.array([1.0, -2.0, 0.0]),
        "point": np.array([[0.0, 0.0], [0.0, 0.0], [0.05, 0.0]]),
    }
    series = io.VTKSeries(tmp_path / "vtk", name="run")
    series.write(state, forces=types.SimpleNamespace(**forces))   # attributes, as engine.ContactForces
    state.time += 1e-3
    files = series.write(state)                                  # history entries instead of forces

    part = meshio.read(files["particles"])
    assert len(part.points) == state.discs.n
    np.testing.assert_array_equal(part.point_data["radius"], state.discs.r)
    np.testing.assert_array_equal(part.point_data["velocity"][:, :2], state.discs.v)
    np.testing.assert_array_equal(part.point_data["rotation"], state.discs.theta)
    np.testing.assert_array_equal(part.points[:, :2], state.discs.xy)

    first = meshio.read(tmp_path / "vtk" / "run_contacts_000000.vtu")
    assert first.cells[0].type == "line" and len(first.cells[0].data) == 3
    np.testing.assert_array_equal(first.cell_data["fn"][0], forces["fn"])
    f = first.cell_data["force"][0]
    np.testing.assert_allclose(f[:, :2], [[10.0, 1.0], [2.0, 20.0], [3.0, 4.0]], atol=1e-12)
    end = first.points[first.cells[0].data[:, 1], :2]
    np.testing.assert_array_equal(end[:2], state.discs.xy[[4, 5]])
    np.testing.assert_array_equal(end[2], [0.05, 0.0])

    hist = meshio.read(files["contacts"])
    assert len(hist.cells[0].data) == state.contacts.n
    np.testing.assert_array_equal(hist.cell_data["delta0"][0], state.contacts.delta0)

    bodies = meshio.read(files["bodies"])
    cell_types = [c.type for c in bodies.cells]
    assert cell_types == ["polygon", "line"]
    assert bodies.cells[0].data.shape == (1, 4) and bodies.cells[1].data.shape == (3, 2)
    np.testing.assert_allclose(bodies.points[:4, :2], state.bodies[0].world_vertices())

    for kind, pvd in series.pvd_paths.items():
        root = ET.parse(pvd).getroot()
        assert root.get("type") == "Collection"
        sets = root.find("Collection").findall("DataSet")
        assert [float(s.get("timestep")) for s in sets] == pytest.approx([state.time - 1e-3, state.time])
        for s in sets:
            assert (pvd.parent / s.get("file")).is_file() and kind in s.get("file")
    assert not list((tmp_path / "vtk").glob("*.tmp"))
