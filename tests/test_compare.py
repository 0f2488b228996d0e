"""Comparison metrics on fields with known answers."""

import math

import numpy as np
import pytest

from pipeline.compare import compare_photo, field_metrics, metrics_rows, read_table, regions_of, wrap_deg, write_table


def _fields(n=200, seed=0):
    rng = np.random.default_rng(seed)
    xy0 = np.column_stack([rng.uniform(0, 0.2, n), rng.uniform(0, 0.1, n)])
    d = np.column_stack([np.where(xy0[:, 1] < 0.05, 4e-3, 0.0) + rng.normal(0, 2e-4, n), rng.normal(0, 2e-4, n)])
    rot = rng.normal(0, 5, n)
    return xy0, d, rot


def _track(ids, d, rot):
    return {"id": ids, "dx_m": d[:, 0], "dy_m": d[:, 1], "dtheta_deg": rot, "quality": np.ones(len(ids))}


def test_identical_fields_agree_perfectly():
    xy0, d, rot = _fields()
    ids = np.arange(len(d)) + 100
    table = compare_photo(_track(ids, d, rot), ids, xy0, d, rot, 0.05, 0.0135)
    m = field_metrics(table)
    assert m["n"] == len(d)
    assert m["rmse_m"] == 0.0 and m["rotation_rmse_deg"] == 0.0
    assert m["correlation"] == pytest.approx(1.0)
    assert m["mean_angle_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["rotation_sign_agreement"] == 1.0


def test_known_offset_rotation_and_sign_flip():
    xy0, d, rot = _fields()
    ids = np.arange(len(d))
    # model displaced by a constant vector (3, 4) um and rotations of the opposite sign
    table = compare_photo(_track(ids, d, rot), ids, xy0, d + [3e-6, 4e-6], -rot, 0.05, 0.0135)
    m = field_metrics(table)
    assert m["rmse_m"] == pytest.approx(5e-6, rel=1e-9)
    big = np.abs(rot) > 1.0
    assert m["rotation_sign_agreement"] == pytest.approx(0.0)
    assert m["rotation_rmse_deg"] == pytest.approx(math.sqrt(np.mean((2 * rot) ** 2)), rel=1e-9)
    assert big.any()
    # the model field turned by 90 degrees: every vector at right angles
    turn = np.column_stack([-d[:, 1], d[:, 0]])
    m90 = field_metrics(compare_photo(_track(ids, d, rot), ids, xy0, turn, rot, 0.05, 0.0135))
    assert m90["mean_angle_deg"] == pytest.approx(90.0, abs=1e-6)


def test_unlinked_and_unknown_rods_are_left_out_and_regions():
    xy0, d, rot = _fields(50)
    ids = np.arange(50)
    tr = _track(ids, d.copy(), rot)
    tr["dx_m"][:5] = np.nan          # no justified link
    tr["id"] = tr["id"].copy()
    tr["id"][5] = 999                # not in the model
    table = compare_photo(tr, ids, xy0, d, rot, 0.05, 0.01)
    assert len(table["id"]) == 44
    rows = metrics_rows(table, 0.004)
    assert [r["region"] for r in rows] == ["all", "lower", "shear", "upper"]
    assert sum(r["n"] for r in rows[1:]) == rows[0]["n"] == 44
    assert list(regions_of([0.0, 0.045, 0.05, 0.061], 0.05, 0.01)) == ["lower", "shear", "shear", "upper"]


def test_wrap_and_round_trip(tmp_path):
    assert list(wrap_deg([180, -180, 190, 540, -10])) == [180, 180, -170, 180, -10]
    xy0, d, rot = _fields(20)
    ids = np.arange(20)
    table = compare_photo(_track(ids, d, rot), ids, xy0, d, rot, 0.05, 0.01)
    write_table(tmp_path / "t.csv", table)
    back = read_table(tmp_path / "t.csv")
    assert np.array_equal(back["id"], table["id"])
    assert np.allclose(back["dx_sim_m"], table["dx_sim_m"], rtol=1e-8)
    assert list(back["region"]) == list(table["region"])
