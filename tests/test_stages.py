"""Stage caching: skip when inputs and settings are unchanged, redo otherwise."""

import json

import pytest

from pipeline.stages import STAGE_FILE, run_stage


def test_skip_redo_and_force(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("a")
    calls = []

    def fn(folder):
        calls.append(1)
        (folder / "out.txt").write_text(src.read_text().upper())
        return {"n": len(calls)}

    out = tmp_path / "stage"
    assert run_stage("s", out, [src], {"k": 1}, fn, outputs=["out.txt"]).status == "ran"
    again = run_stage("s", out, [src], {"k": 1}, fn, outputs=["out.txt"])
    assert again.status == "skipped" and again.value == {"n": 1} and len(calls) == 1
    assert run_stage("s", out, [src], {"k": 2}, fn, outputs=["out.txt"]).status == "ran"   # settings changed
    src.write_text("b")
    assert run_stage("s", out, [src], {"k": 2}, fn, outputs=["out.txt"]).status == "ran"   # input changed
    assert (out / "out.txt").read_text() == "B"
    assert run_stage("s", out, [src], {"k": 2}, fn, force=True, outputs=["out.txt"]).status == "ran"
    (out / "out.txt").unlink()
    assert run_stage("s", out, [src], {"k": 2}, fn, outputs=["out.txt"]).status == "ran"   # output missing
    assert len(calls) == 5


def test_a_failed_stage_is_redone(tmp_path):
    out = tmp_path / "stage"

    def boom(folder):
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        run_stage("s", out, [], {}, boom)
    assert json.loads((out / STAGE_FILE).read_text())["completed"] is False
    assert run_stage("s", out, [], {}, lambda f: 3).status == "ran"


def test_a_stage_that_runs_again_says_why(tmp_path):
    src = tmp_path / "particles.csv"
    src.write_text("a")

    def fn(folder):
        (folder / "out.txt").write_text("x")

    def run(settings, force=False):
        return run_stage("s", tmp_path / "stage", [src], settings, fn, force=force, outputs=["out.txt"])

    cfg = {"test": {"x_max_m": 0.01, "rate_m_per_s": 0.01}, "run": {"seed": 0}}
    assert run(cfg).reason == ""                                      # never ran before
    cfg2 = {"test": {"x_max_m": 0.012, "rate_m_per_s": 0.01}, "run": {"seed": 0}}
    assert run(cfg2).reason == "settings changed: test.x_max_m 0.01 -> 0.012"
    many = {"test": {"x_max_m": 1, "rate_m_per_s": 2 / 3}, "run": {"seed": 3}, "new": {"a": [1] * 40}}
    assert run(many).reason == ("settings changed: new.a (none) -> [1, 1, 1, 1, 1, 1, 1, 1, 1,..., run.seed 0 -> 3, "
                                "test.rate_m_per_s 0.01 -> 0.666667 and 1 more")
    src.write_text("b")
    assert run(many).reason == f"input changed: {tmp_path.name}/particles.csv"
    assert run(many, force=True).reason == "--force"
    (tmp_path / "stage" / "out.txt").unlink()
    assert run(many).reason == "output missing: out.txt"
    assert run(many).status == "skipped"
    record = json.loads((tmp_path / "stage" / STAGE_FILE).read_text())
    record["completed"] = False
    (tmp_path / "stage" / STAGE_FILE).write_text(json.dumps(record))
    assert run(many).reason == "the last run of it did not finish"
    record = json.loads((tmp_path / "stage" / STAGE_FILE).read_text())
    record["version"] = "0.0.1"
    record["key"] = "another"
    (tmp_path / "stage" / STAGE_FILE).write_text(json.dumps(record))
    assert run(many).reason.startswith("rodshear 0.0.1 made it, this is ")
