"""Tests of curvao.config: schema, cross-checks, error messages, merging, helpers."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml

from curvao import config as C
from curvao.config import loading, reference
from curvao.config.sections.root import Settings, section_class

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "config.yaml"
QUICK = REPO / "config" / "quick.yaml"
TEST = REPO / "config" / "test.yaml"


@pytest.fixture(scope="module")
def default_cfg() -> dict:
    return C.load_config(DEFAULT)


def _with(cfg: dict, update: dict) -> dict:
    out = copy.deepcopy(cfg)
    loading._deep_merge(out, update)
    return out


def _error(cfg: dict) -> str:
    with pytest.raises(C.ConfigError) as info:
        C.validate_config(cfg)
    return str(info.value)


def test_schema_is_valid_draft_2020_12():
    schema = C.load_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)


def test_schema_covers_exactly_the_default_keys(default_cfg):
    # Every mapping in config.yaml is an object schema listing exactly its keys, all
    # required and no others allowed.
    def walk(value, schema, where):
        if isinstance(value, dict):
            extra = schema.get("additionalProperties")
            if isinstance(extra, dict):  # free-named entries, e.g. adaptive.scenarios
                for key, sub in value.items():
                    assert set(sub) <= set(extra["properties"]), f"{where}.{key}"
                    assert set(extra["required"]) <= set(sub), f"{where}.{key}"
                return
            assert extra is False, where
            assert set(schema["properties"]) == set(value), where
            assert set(schema["required"]) == set(value), where
            for key, sub in value.items():
                walk(sub, schema["properties"][key], f"{where}.{key}")

    walk(default_cfg, C.load_schema(), "<root>")


def test_default_config_validates(default_cfg):
    assert default_cfg["loop"]["gain"] == 0.5
    assert default_cfg["source"]["zero_point"] == 1.0e13
    assert C.validate_config(default_cfg) is default_cfg


def test_default_reads_the_same_through_snakemake_yaml(default_cfg):
    # Snakemake reads config files with PyYAML (YAML 1.1) via yte; the values must agree.
    with open(DEFAULT, encoding="utf-8") as f:
        plain = yaml.safe_load(f)
    assert plain == default_cfg
    C.validate_config(plain)


@pytest.mark.parametrize("override", [QUICK, TEST], ids=["quick", "test"])
def test_override_files_validate(override):
    cfg = C.load_config(DEFAULT, override)
    with open(override, encoding="utf-8") as f:
        changed = yaml.safe_load(f)
    # Override files only name keys that exist in the default.
    default = yaml.safe_load(DEFAULT.read_text(encoding="utf-8"))

    def check(upd, base, where):
        for key, value in upd.items():
            assert key in base, f"{where}.{key}"
            if isinstance(value, dict) and key != "defocus_m":
                check(value, base[key], f"{where}.{key}")

    check(changed, default, "<root>")
    assert cfg != default


def test_quick_keeps_the_physics(default_cfg):
    quick = C.load_config(DEFAULT, QUICK)
    for section in ("telescope", "wfs", "dm", "source", "atmosphere", "calibration"):
        assert quick[section] == default_cfg[section], section
    np.testing.assert_array_equal(C.defocus_values(quick), np.round(np.arange(1, 10) * 0.2, 9))
    assert quick["loop"]["iterations"] == 500


def test_test_system_values():
    cfg = C.load_config(DEFAULT, TEST)
    assert cfg["telescope"]["pupil_pixels"] == 48
    assert cfg["dm"]["influence_pixels"] == 52
    assert cfg["wfs"]["rings"] == [4, 8]
    assert cfg["wfs"]["grid"] == 128
    assert cfg["atmosphere"]["screen_pixels"] == [64, 256]
    assert (cfg["loop"]["iterations"], cfg["loop"]["discard_iterations"]) == (200, 20)
    assert cfg["imaging"]["exposure_iterations"] == 20
    np.testing.assert_array_equal(C.defocus_values(cfg), [0.5, 1.0])


def test_merge_order_lists_replaced_and_overrides_last(tmp_path):
    a = tmp_path / "a.yaml"
    a.write_text("wfs:\n  rings: [3]\nloop:\n  gain: 0.2\n", encoding="utf-8")
    cfg = C.load_config(DEFAULT, a, overrides={"loop": {"gain": 0.7}})
    assert cfg["wfs"]["rings"] == [3]  # list replaced, not appended
    assert cfg["wfs"]["wavelength_m"] == 0.7e-6  # sibling keys kept
    assert cfg["loop"]["gain"] == 0.7
    assert cfg["loop"]["iterations"] == 3000


@pytest.mark.parametrize(
    ("update", "key", "value", "allowed"),
    [
        ({"colour": 1}, "'colour'", "unknown key", "telescope"),
        ({"wfs": {"colour": "red"}}, "'wfs.colour'", "unknown key", "rings"),
        ({"source": {"magnitude": "bright"}}, "'source.magnitude'", "'bright'", "a number"),
        ({"source": {"magnitude": -10}}, "'source.magnitude'", "-10", ">= -5 and <= 30"),
        ({"loop": {"gain": 0}}, "'loop.gain'", ": 0 ", "> 0 and <= 2"),
        ({"loop": {"gain": 2.5}}, "'loop.gain'", "2.5", "> 0 and <= 2"),
        ({"bank": {"defocus_m": {"start": 0}}}, "'bank.defocus_m.start'", ": 0 ", "> 0"),
        (
            {"telescope": {"obstruction_m": 7.9}},
            "'telescope.obstruction_m'",
            "7.9",
            "< telescope.diameter_m",
        ),
        (
            {"loop": {"discard_iterations": 3000}},
            "'loop.discard_iterations'",
            "3000",
            "< loop.iterations",
        ),
        (
            {"source": {"zero_point_per": "pupil"}},
            "'source.zero_point_per'",
            "'pupil'",
            "'m2', 'aperture'",
        ),
        ({"wfs": {"grid": 8}}, "'wfs.grid'", ": 8 ", "'auto'"),
        ({"wfs": {"rings": []}}, "'wfs.rings'", "[]", "non-empty list"),
        ({"wfs": {"rings": [8, 0]}}, "'wfs.rings[1]'", ": 0 ", ">= 1"),
        ({"telescope": {"pupil_pixels": 220.0}}, "'telescope.pupil_pixels'", "220.0", "integer"),
        ({"dm": {"influence_pixels": 200}}, "'dm.influence_pixels'", "200", ">= telescope"),
        (
            {"atmosphere": {"screen_pixels": [200, 2048]}},
            "'atmosphere.screen_pixels[0]'",
            "200",
            ">= dm.influence_pixels",
        ),
        ({"atmosphere": {"screen_file": "s.fits"}}, "'atmosphere.screen_file'", "s.fits", ".npy"),
        ({"atmosphere": {"outer_scale_m": 0}}, "'atmosphere.outer_scale_m'", ": 0 ", "null"),
        (
            {"bank": {"defocus_m": {"start": 2.0, "stop": 1.0}}},
            "'bank.defocus_m.start'",
            "2.0",
            "<= bank.defocus_m.stop",
        ),
        ({"bank": {"defocus_m": {"stop": 600.0}}}, "'bank.defocus_m.stop'", "600.0", "474"),
        ({"bank": {"defocus_m": {"stop": 2.95}}}, "'bank.defocus_m.stop'", "2.95", "whole"),
        ({"source": {"photon_noise": "yes"}}, "'source.photon_noise'", "'yes'", "true or false"),
    ],
)
def test_error_names_key_value_and_allowed(default_cfg, update, key, value, allowed):
    message = _error(_with(default_cfg, update))
    assert message.startswith(f"config key {key}:"), message
    assert value in message, message
    assert allowed in message, message
    assert "\n" not in message


def test_missing_key_is_named(default_cfg):
    cfg = copy.deepcopy(default_cfg)
    del cfg["loop"]["gain"]
    assert _error(cfg).startswith("config key 'loop.gain': missing")


def test_exponent_without_sign_gets_a_hint(default_cfg):
    # PyYAML (and so Snakemake) reads 1.0e13 as the string '1.0e13'.
    assert yaml.safe_load("x: 1.0e13")["x"] == "1.0e13"
    message = _error(_with(default_cfg, {"source": {"zero_point": "1.0e13"}}))
    assert "'source.zero_point'" in message and "1.0e+13" in message


def test_bool_is_not_a_number(default_cfg):
    message = _error(_with(default_cfg, {"seed": True}))
    assert message.startswith("config key 'seed': true is not allowed")


def test_grid_auto_and_minimum_for_outer_ring(default_cfg):
    C.validate_config(_with(default_cfg, {"wfs": {"grid": "auto"}}))
    # 1.6 pupil radii of a 220-px pupil need 352 px.
    C.validate_config(_with(default_cfg, {"wfs": {"grid": 352}}))
    assert "352" in _error(_with(default_cfg, {"wfs": {"grid": 351}}))


def test_malformed_yaml_names_the_path(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop:\n  gain: [0.5\n", encoding="utf-8")
    with pytest.raises(C.ConfigError, match="malformed YAML") as info:
        C.load_config(DEFAULT, bad)
    assert str(bad) in str(info.value)


@pytest.mark.parametrize("text", ["- 1\n- 2\n", "", "just text\n"])
def test_non_mapping_file_names_the_path(tmp_path, text):
    bad = tmp_path / "list.yaml"
    bad.write_text(text, encoding="utf-8")
    with pytest.raises(C.ConfigError, match="mapping") as info:
        C.load_config(bad)
    assert str(bad) in str(info.value)


def test_duplicate_key_and_missing_file_name_the_path(tmp_path):
    dup = tmp_path / "dup.yaml"
    dup.write_text("loop:\n  gain: 0.5\n  gain: 0.6\n", encoding="utf-8")
    with pytest.raises(C.ConfigError, match="duplicate key") as info:
        C.load_config(DEFAULT, dup)
    assert str(dup) in str(info.value)
    missing = tmp_path / "nope.yaml"
    with pytest.raises(C.ConfigError) as info:
        C.load_config(missing)
    assert str(missing) in str(info.value)


def test_validate_returns_config_unchanged(default_cfg):
    before = copy.deepcopy(default_cfg)
    C.validate_config(default_cfg)
    assert default_cfg == before


def test_config_hash_stable_and_sensitive(default_cfg):
    h = C.config_hash(default_cfg)
    assert len(h) == 16 and int(h, 16) >= 0
    assert C.config_hash(copy.deepcopy(default_cfg)) == h
    reordered = dict(reversed(list(default_cfg.items())))
    assert C.config_hash(reordered) == h
    assert C.config_hash(C.load_config(DEFAULT)) == h
    assert C.config_hash(_with(default_cfg, {"loop": {"gain": 0.6}})) != h
    assert C.config_hash(_with(default_cfg, {"seed": 1})) != h


def test_defocus_values_default(default_cfg):
    values = C.defocus_values(default_cfg)
    assert values.shape == (30,)
    np.testing.assert_array_equal(values, np.round(np.arange(1, 31) * 0.1, 9))
    assert values[0] == 0.1 and values[-1] == 3.0


def test_defocus_values_single_and_fp_robust(default_cfg):
    one = _with(default_cfg, {"bank": {"defocus_m": {"start": 0.6, "stop": 0.6}}})
    np.testing.assert_array_equal(C.defocus_values(one), [0.6])
    # (0.7 - 0.1) / 0.2 = 2.9999999999999996 in floating point: still 4 values.
    odd = _with(default_cfg, {"bank": {"defocus_m": {"start": 0.1, "stop": 0.7, "step": 0.2}}})
    np.testing.assert_array_equal(C.defocus_values(odd), [0.1, 0.3, 0.5, 0.7])


def test_defocus_label_round_trip(default_cfg):
    assert C.defocus_label(0.6) == "0.600"
    assert C.defocus_label(np.float64(3.0)) == "3.000"
    labels = [C.defocus_label(v) for v in C.defocus_values(default_cfg)]
    assert len(set(labels)) == len(labels)
    for value, label in zip(C.defocus_values(default_cfg), labels, strict=True):
        assert C.parse_defocus_label(label) == value
    for bad in ("0.6", "abc", "0.600\n", "0.6000"):
        with pytest.raises(ValueError):
            C.parse_defocus_label(bad)


def test_defocus_not_on_millimetre_grid_rejected(default_cfg):
    cfg = _with(default_cfg, {"bank": {"defocus_m": {"start": 0.1005, "stop": 0.3005}}})
    assert "bank.defocus_m" in _error(cfg)


def test_sweep_axes_of_the_paper(default_cfg):
    seeing, defocus, gain = C.sweep_axes(default_cfg)
    assert seeing.size == 22 and seeing[0] == 0.2 and seeing[-1] == 1.4
    np.testing.assert_array_equal(defocus, np.round(np.arange(1, 19) * 0.1, 9))
    np.testing.assert_array_equal(gain, np.round(np.arange(1, 11) * 0.1, 9))


def test_sweep_defocus_must_be_in_the_bank():
    with pytest.raises(C.ConfigError, match=r"sweep\.defocus_m.*bank"):
        C.load_config(
            DEFAULT, overrides={"sweep": {"defocus_m": {"start": 0.15, "stop": 0.15, "step": 0.1}}}
        )


def test_sweep_gain_out_of_range():
    with pytest.raises(C.ConfigError, match=r"sweep\.gain\.stop"):
        C.load_config(
            DEFAULT, overrides={"sweep": {"gain": {"start": 0.1, "stop": 2.5, "step": 0.1}}}
        )


def test_generated_files_follow_the_model():
    # The default file, the JSON schema file and the reference page are written from the
    # model by `python -m curvao.config.reference`; none may differ from it.
    assert reference.stale_files(REPO) == []


def test_defaults_are_the_default_file(default_cfg):
    # load_config starts from the model's defaults; the file a user reads says the same,
    # with the same types (1 and 1.0 hash differently).
    as_read = yaml.safe_load(DEFAULT.read_text(encoding="utf-8"))
    as_model = reference.default_config()
    assert json.dumps(as_read, sort_keys=True) == json.dumps(as_model, sort_keys=True)
    assert json.dumps(default_cfg, sort_keys=True) == json.dumps(as_model, sort_keys=True)


def test_a_key_of_the_model_is_a_key_of_the_schema_and_the_page():
    # every field of every section appears in the schema and on the reference page
    page = (REPO / reference.REFERENCE_PAGE).read_text(encoding="utf-8")
    schema = C.load_schema()
    for path, _ in _model_leaves(Settings, ()):
        node = schema
        for part in path:
            node = node["properties"][part]
        assert f"`{'.'.join(path)}`" in page, path


def _model_leaves(model, prefix):
    for name, info in model.model_fields.items():
        section = section_class(info)
        if section is not None:
            yield from _model_leaves(section, (*prefix, name))
        else:
            yield (*prefix, name), info
