"""The speed benchmark's packing and its command line (not its speed: that is measured by
running ``python -m dem.bench``, not in tests)."""

from __future__ import annotations

import json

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
