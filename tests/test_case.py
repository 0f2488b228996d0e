"""The case-file schema: defaults, overrides, and one-line errors for bad keys and values."""

import pytest

from pipeline.case import SCHEMA, defaults, friction_angles, load_config, parse_override
from pipeline.errors import ConfigError


def test_defaults_are_the_papers_test_conditions():
    cfg = load_config(None)
    # 0.5 kgf/cm^2 = 0.5 * 9.80665 N / 1e-4 m^2
    assert cfg["test"]["surcharge_Pa"] == pytest.approx(0.5 * 9.80665e4, rel=1e-3)
    assert cfg["material"]["phi_mu_deg"] == 16.0
    assert cfg["imaging"]["diameters_cm"] == [0.5, 0.9]
    assert cfg["apparatus"]["width_m"] == 0.20
    assert cfg["test"]["x_max_m"] == 0.01


def test_every_key_has_a_default_or_is_optional():
    for section, keys in SCHEMA.items():
        for key, field in keys.items():
            assert field.doc, f"{section}.{key} has no description"
            if field.default is None:
                assert field.optional, f"{section}.{key} has no default"


def test_file_and_overrides(tmp_path):
    p = tmp_path / "case.toml"
    p.write_text(
        '[imaging]\npx_per_cm = 40\n[material]\nphi_mu_deg = [16, 8]\n'
        '[[photos.during]]\nfile = "x040.jpg"\nx_m = 0.004\n'
    )
    cfg = load_config(p, overrides=["test.rate_m_per_s=0.02", "imaging.px_per_cm=auto"])
    assert cfg["imaging"]["px_per_cm"] is None
    assert friction_angles(cfg) == [16.0, 8.0]
    assert cfg["photos"]["during"] == [{"file": "x040.jpg", "x_m": 0.004}]
    assert cfg["test"]["rate_m_per_s"] == 0.02
    # the defaults object is not shared between calls
    assert defaults()["test"]["rate_m_per_s"] == 0.01


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("material.phi_mu=8", "did you mean 'material.phi_mu_deg'"),
        ("materal.phi_mu_deg=8", "did you mean 'material'"),
        ("test.rate_m_per_s=-1", "out of range"),
        ("test.surcharge_Pa=abc", "must be a number"),
        ("apparatus.gap_m=0.006", "smallest rod"),
        ("material.preset=yamamoto", "did you mean 'yamamoto_matsuoka'"),
        ("run.seed=1.5", "whole number"),
        ("phi_mu_deg=8", "section.key=value"),
        # what a number given as text probably meant
        ("test.x_max_m=0,004", "got the string '0,004' (the decimal mark is a point, and a list is written in brackets"),
        ("material.phi_mu_deg=16,8", "got the string '16,8' (the decimal mark is a point, and a list is written in"),
        ("test.surcharge_Pa=49kPa", "got the string '49kPa' (give the bare number: the key's name ends in its unit"),
        ("test.x_max_m=1 cm", "(give the bare number"),
        ("imaging.diameters_cm=0.5,0.9", "got the string '0.5,0.9' (write [0.5,0.9])"),
    ],
)
def test_bad_overrides_give_one_line_errors(override, fragment):
    with pytest.raises(ConfigError) as info:
        load_config(None, overrides=[override])
    msg = str(info.value)
    assert fragment in msg
    assert "\n" not in msg


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[test\nx_max_m = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[[photos.during]]\nfile = "a.jpg"\n')
    with pytest.raises(ConfigError, match="x_m"):
        load_config(wrong)


def test_parse_override_types():
    assert parse_override("test.x_max_m=1e-2") == ("test", "x_max_m", 0.01)
    assert parse_override("imaging.free_sizes=true") == ("imaging", "free_sizes", True)
    assert parse_override("material.preset=yamamoto_matsuoka")[2] == "yamamoto_matsuoka"


def test_threads_zero_shares_the_cores_among_parallel_runs(monkeypatch):
    import pipeline.case as case

    monkeypatch.setattr(case, "usable_cores", lambda: 4)
    cfg = load_config(None, [])
    assert cfg["run"]["threads"] == 0  # the default: decide at run time
    assert case.resolve_threads(cfg)["run"]["threads"] == 4
    assert case.resolve_threads(cfg, parallel_runs=2)["run"]["threads"] == 2
    assert case.resolve_threads(cfg, parallel_runs=8)["run"]["threads"] == 1
    assert cfg["run"]["threads"] == 0  # the caller's dict is left alone
    fixed = load_config(None, ["run.threads=3"])
    assert case.resolve_threads(fixed, parallel_runs=2)["run"]["threads"] == 3


def test_more_threads_than_cores_in_parallel_runs_are_warned_about(monkeypatch, caplog):
    """run.threads = 2 in two runs at once on 2 cores made the sample case's shear tests 6x
    slower (0.09 cm in 60 s against 0.1 cm in 10 s), without a word."""
    import pipeline.case as case

    monkeypatch.setattr(case, "usable_cores", lambda: 2)
    with caplog.at_level("WARNING", logger="pipeline.case"):
        assert case.resolve_threads(load_config(None, ["run.threads=2"]), parallel_runs=2)["run"]["threads"] == 2
    assert [r.getMessage() for r in caplog.records] == [
        "run.threads = 2 in each of 2 model runs at once asks for 4 threads on 2 cores: a run's threads wait for each "
        "other at every step, so the runs go several times slower (6x on the sample case); set run.threads = 0 to "
        "share the cores, or run.processes = 1"]
    caplog.clear()
    with caplog.at_level("WARNING", logger="pipeline.case"):
        case.resolve_threads(load_config(None, []), parallel_runs=2)            # auto: one thread each
        case.resolve_threads(load_config(None, ["run.threads=2"]))              # one run: the engine caps it
        case.resolve_threads(load_config(None, ["run.threads=1"]), parallel_runs=3)  # no barriers to wait at
    assert caplog.records == []


def test_a_shear_displacement_in_centimetres_is_refused(tmp_path):
    """x_m = 0.4 meant 0.4 cm: in metres it is twice the 20 cm box's width. Before, the run
    went ahead and tracked the photo with a prior shift of 40 cm."""
    case = tmp_path / "case.toml"
    case.write_text('[[photos.during]]\nfile = "a.jpg"\nx_m = 0.002\n[[photos.during]]\nfile = "b.jpg"\nx_m = 0.4\n')
    with pytest.raises(ConfigError) as info:
        load_config(case)
    assert str(info.value) == ("photos.during[1].x_m = 0.4 m is half the box's width (20 cm) or more: it is in metres "
                               "(0.4 cm would be 0.004); give the shear displacement in metres")
    with pytest.raises(ConfigError, match=r"^test.x_max_m = 0.15 m is half the box's width \(30 cm\)"):
        load_config(None, ["test.x_max_m=0.15", "apparatus.width_m=0.3"])
    assert load_config(None, ["test.x_max_m=0.099"])["test"]["x_max_m"] == 0.099  # below half of 20 cm: allowed


def test_a_byte_order_mark_and_windows_line_ends_are_read(tmp_path):
    """Notepad writes a UTF-8 byte-order mark and CRLF: before, "not valid TOML: Invalid
    statement (at line 1, column 1)"."""
    case = tmp_path / "case.toml"
    case.write_bytes(b"\xef\xbb\xbf[material]\r\nphi_mu_deg = 12\r\n")
    assert load_config(case)["material"]["phi_mu_deg"] == 12.0


def test_a_case_file_in_latin_1_is_refused_with_the_line(tmp_path):
    case = tmp_path / "case.toml"
    case.write_bytes(b"[material]\n# friction 16\xb0\nphi_mu_deg = 16\n")
    with pytest.raises(ConfigError) as info:
        load_config(case)
    assert str(info.value) == (f"{case} is not UTF-8 text (line 2 holds byte 0xb0, e.g. a degree sign saved as "
                               "Latin-1); save the file as UTF-8")


def test_one_number_for_a_list_is_the_list_of_one():
    cfg = load_config(None, ["imaging.distortion=-0.02", "imaging.diameters_cm=0.5"])
    assert cfg["imaging"]["distortion"] == [-0.02] and cfg["imaging"]["diameters_cm"] == [0.5]
    with pytest.raises(ConfigError, match="imaging.roi_px must be a list of numbers in brackets"):
        load_config(None, ["imaging.roi_px=5"])  # takes 4


def test_the_papers_preset_on_other_rods_is_warned_about_and_the_derived_one_used_on_request():
    from dem import materials
    from pipeline.model_stages import contact_law, preset_note

    assert preset_note(load_config()) is None                                   # the paper's rods
    assert preset_note(load_config(None, ["imaging.diameters_cm=[0.8, 1.0]"])) is None   # within 20 %
    note = preset_note(load_config(None, ["imaging.diameters_cm=[0.3, 0.5]"]))
    assert "the largest rods here are 0.5 cm, on which its dashpots are 1.8 times critical" in note
    assert 'set material.preset = "derived"' in note
    cfg = load_config(None, ["imaging.diameters_cm=[0.3, 0.5]", "material.preset=derived",
                             "material.young_modulus_Pa=69e9", "test.surcharge_Pa=30000"])
    assert preset_note(cfg) is None
    law = contact_law(cfg, 12.0)
    pre = materials.derived_preset([0.003, 0.005], surcharge_Pa=30000.0, young=69e9, phi_mu_deg=12.0,
                                   phi_uw_deg=cfg["material"]["phi_uw_deg"])
    assert law.disc_disc == pre.disc_disc and law.disc_box == pre.disc_box
    assert law.disc_plate.kn == pre.disc_plate.kn and law.disc_plate.eta_n == pre.disc_plate.eta_n
