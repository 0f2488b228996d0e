"""The speed benchmark's packing and its command line (not its speed: that is measured by
running ``python -m dem.bench``, not in tests)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dem import bench
from dem.engine import Simulation
from dem.model import paper_law


def test_the_benchmark_packing_stays_jammed_and_calm_when_n_is_not_a_square():
    # 5,000 = 70.7^2: the old square-grid start left a part-empty row, and the packing
    # flowed into it (3.6 -> 3.1 contacts per disc in 4,000 steps, 1.5 by 6,000, with 30% of
    # its strain energy turned kinetic). A jammed packing at rest keeps its contacts.
    st = bench.dense_packing(5000, rng=0)
    sim = Simulation(st, paper_law(), gravity=(0.0, -9.81))
    sim.run(n_steps=1)
    strain0 = sim.energy_terms()["strain"]
    counts = [sim.contacts_per_particle()]
    for _ in range(6):
        sim.run(n_steps=1000)
        counts.append(sim.contacts_per_particle())
    assert 3.3 <= counts[0] <= 3.8  # "about 3.5 contacts per disc"
    assert min(counts) >= 3.2, counts
    assert counts[-1] >= 0.9 * counts[0], counts
    assert sim.energy_terms()["kinetic"] < 0.05 * strain0


def test_the_benchmark_prints_one_json_line_with_the_promised_keys(capsys):
    assert bench.main(["--n", "150", "--steps", "20", "--repeats", "1", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    res = json.loads(lines[0])
    for key in ("n", "steps", "threads", "contacts_per_particle", "particle_steps_per_s", "compile_s"):
        assert key in res
    assert isinstance(res["cpu"], str) and res["cpu"].strip()  # a figure names the machine it came from
    assert (res["n"], res["steps"], res["threads"]) == (150, 20, 1)
    assert res["particle_steps_per_s"] > 0.0
    assert res["contacts_per_particle"] > 2.0



def test_the_lammps_twin_of_the_packing_stays_jammed_without_reference_overlaps():
    st = bench.dense_packing(600, rng=0)
    twin = bench.lammps_twin(st)
    assert twin.contacts.n == 0                      # nothing LAMMPS could not start from
    np.testing.assert_array_equal(twin.discs.xy, st.discs.xy)
    np.testing.assert_array_equal(twin.discs.r, st.discs.r)
    sim = Simulation(twin, paper_law(), gravity=(0.0, -9.81))
    sim.run(n_steps=1)
    counts = [sim.contacts_per_particle()]
    for _ in range(4):
        sim.run(n_steps=1000)
        counts.append(sim.contacts_per_particle())
    assert min(counts) >= 3.3, counts                # a dense packing for the whole timed run


@pytest.mark.lammps
def test_the_lammps_comparison_times_both_codes_on_the_same_motion(capsys):
    # the two codes are independent: after the same warm-up they agree on the motion only if
    # the deck has the same discs, walls, law and step
    assert bench.main(["--n", "300", "--steps", "200", "--warmup", "1000", "--repeats", "2", "--vs-lammps",
                       "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip())
    lmp = res["lammps"]
    assert lmp["processes"] == 1 and lmp["version"].startswith("LAMMPS")
    assert res["particle_steps_per_s"] > 0 and lmp["particle_steps_per_s"] > 0
    assert res["speedup_vs_lammps"] == pytest.approx(res["particle_steps_per_s"] / lmp["particle_steps_per_s"],
                                                     rel=1e-3)
    ours, theirs = res["pair_contacts_per_particle_after_warmup"], lmp["pair_contacts_per_particle_after_warmup"]
    assert ours > 3.0 and abs(ours - theirs) <= 0.01 * ours
    # LAMMPS starts from v + g dt / 2, exact only without contacts (dem.lammps): close, not equal
    assert res["kinetic_after_warmup"] > 0
    assert lmp["kinetic_after_warmup"] == pytest.approx(res["kinetic_after_warmup"], rel=0.02)


def test_the_passes_timed_one_by_one_make_the_engines_steps():
    # --passes times the passes of a step called one by one from Python: they must be the
    # engine's steps (the same discs at the same places to the last bit), or the figures
    # would time something else
    st = bench.dense_packing(300, rng=0)
    engine = Simulation(st, paper_law(), gravity=(0.0, -9.81))
    by_pass = Simulation(st, paper_law(), gravity=(0.0, -9.81))
    engine.run(n_steps=60)
    t = bench.pass_times(by_pass, 60)
    assert np.array_equal(engine.positions(), by_pass.positions())
    assert np.array_equal(engine.angles(), by_pass.angles())
    assert np.abs(by_pass.positions() - st.discs.xy).max() > 0.0  # they moved
    assert t["walls_and_pairs"] > 0.0 and t["discs"] > 0.0


@pytest.mark.parametrize("extra, words", [(["--threads", "2"], "--threads 1"),
                                          (["--vs-lammps"], "separately")])
def test_passes_with_two_threads_or_lammps_is_a_one_line_error(capsys, extra, words):
    assert bench.main(["--n", "150", "--steps", "10", "--warmup", "10", "--repeats", "1", "--passes", *extra]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_the_lammps_comparison_without_lammps_is_a_one_line_error(monkeypatch, capsys):
    monkeypatch.setenv("RODSHEAR_LMP", "/nonexistent/lmp")
    assert bench.main(["--n", "150", "--steps", "10", "--warmup", "10", "--repeats", "1", "--vs-lammps"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lmp" in err[0] and "apt-get install lammps" in err[0]
