"""Stage caching: skip when inputs and settings are unchanged, redo otherwise."""

import json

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

    try:
        run_stage("s", out, [], {}, boom)
    except RuntimeError:
        pass
    assert json.loads((out / STAGE_FILE).read_text())["completed"] is False
    assert run_stage("s", out, [], {}, lambda f: 3).status == "ran"
