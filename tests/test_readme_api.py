"""The README's Python API example runs as it is printed there."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _api_block() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## Python API"):]
    section = section[:section.index("\n## ", 1)]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the Python API section should hold one example"
    return blocks[0]


def test_the_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sample_images").symlink_to(ROOT / "sample_images")
    exec(compile(_api_block(), "README.md (Python API)", "exec"), {"__name__": "readme_example"})
    out = capsys.readouterr().out.splitlines()
    first = re.fullmatch(r"563 rods, (\d+) tracked, median dx ([0-9.]+) mm", out[0])
    assert first, out[0]
    # the photo at x = 2 mm: the rods move with the lower box, by less above the shear plane
    assert int(first[1]) >= 550 and 0.5 < float(first[2]) <= 2.0
    last = re.fullmatch(r"peak \(tau/sigma\)a ([0-9.]+) energy balance error (\S+)", out[1])
    assert last, out[1]
    assert 0.1 < float(last[1]) < 1.0 and float(last[2]) < 5e-3
    assert (tmp_path / "out" / "api_shear" / "timeseries.csv").is_file()
