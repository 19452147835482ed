"""Tests of curvao.config.settings: the configuration parsed once into typed, frozen settings."""

from __future__ import annotations

import copy
import pickle
import re
from pathlib import Path

import numpy as np
import pydantic
import pytest

from curvao import config as C
from curvao.config import settings as S

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "config.yaml"
CONFIGS = [
    (DEFAULT,),
    (DEFAULT, REPO / "config" / "quick.yaml"),
    (DEFAULT, REPO / "config" / "test.yaml"),
]


@pytest.fixture(scope="module")
def default_cfg() -> dict:
    return C.load_config(DEFAULT)


def _leaves(value, path=()):
    """Dotted keys of every leaf of a nested mapping (lists and scalars are leaves)."""
    if isinstance(value, dict):
        for key, sub in value.items():
            yield from _leaves(sub, (*path, str(key)))
    else:
        yield path, value


def _attribute(settings: S.Settings, path: tuple[str, ...]):
    """The settings attribute of a dotted configuration key (scenarios by name)."""
    node = settings
    for i, part in enumerate(path):
        if isinstance(node, S.AdaptiveSettings) and part == "scenarios":
            return _attribute(node.scenario(path[i + 1]), path[i + 2 :])
        node = getattr(node, part)
    return node


def _as_plain(value):
    if isinstance(value, pydantic.BaseModel):
        return {name: _as_plain(getattr(value, name)) for name in type(value).model_fields}
    if isinstance(value, tuple):
        return [_as_plain(v) for v in value]
    return value


@pytest.mark.parametrize("paths", CONFIGS, ids=["default", "quick", "test"])
def test_every_configured_key_is_a_setting_of_the_same_value(paths):
    """No key of the configuration is dropped or changed on the way into the settings:
    every leaf reads back (grids as their expanded values, checked below)."""
    cfg = C.load_config(*paths)
    settings = S.parse_settings(cfg, validate=False)
    grids = {("bank", "defocus_m"), *(("sweep", k) for k in ("seeing_arcsec", "defocus_m", "gain"))}
    for path, value in _leaves(cfg):
        if path[:2] in grids:
            continue
        got = _as_plain(_attribute(settings, path))
        if isinstance(value, list):
            assert got == value, path
        elif path == ("sweep", "security") or value is None:
            assert got is None, path
        else:
            assert (got == value and type(got) is type(value)) or (
                isinstance(value, int) and isinstance(got, float) and got == value
            ), (path, value, got)


@pytest.mark.parametrize("paths", CONFIGS, ids=["default", "quick", "test"])
def test_grids_and_hashes_are_those_of_the_mapping(paths):
    cfg = C.load_config(*paths)
    settings = S.parse_settings(cfg, validate=False)
    for got, want in zip(settings.sweep.axes(), C.sweep_axes(cfg), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(settings.bank.defocus_values(), C.defocus_values(cfg))
    assert settings.config_hash == C.config_hash(cfg)
    for stage in C.STAGE_SECTIONS:
        assert settings.stage_hash(stage) == C.stage_hash(cfg, stage)
    assert settings.stage_hash("all") == C.config_hash(cfg)
    with pytest.raises(ValueError, match="unknown stage"):
        settings.stage_hash("nope")


def test_settings_are_frozen_and_pickle(default_cfg):
    settings = S.parse_settings(default_cfg, validate=False)
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        settings.loop.iterations = 10  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        settings.seed = 1  # type: ignore[misc]
    back = pickle.loads(pickle.dumps(settings))  # dask ships them to worker processes
    assert back == settings and back.stage_hashes == settings.stage_hashes


def test_parsing_validates_first(default_cfg):
    bad = copy.deepcopy(default_cfg)
    bad["loop"]["iterations"] = float("nan")
    with pytest.raises(C.ConfigError, match=r"loop\.iterations"):
        S.parse_settings(bad)
    bad = copy.deepcopy(default_cfg)
    bad["telescope"]["obstruction_m"] = 8.0
    with pytest.raises(C.ConfigError, match=r"telescope\.obstruction_m"):
        S.parse_settings(bad)


def test_derived_values(default_cfg):
    settings = S.parse_settings(default_cfg, validate=False)
    assert settings.telescope.pixel_size_m == 7.9 / 220
    assert settings.telescope.focal_length_m == 60 * 7.9
    assert settings.wfs.n_subapertures == 80
    assert settings.adaptive.step_s == 1000 / 200.0
    assert settings.realizations.of("sweep") == default_cfg["realizations"]["count"]
    assert settings.realizations.of("k3") == default_cfg["realizations"]["k3"]
    with pytest.raises(ValueError, match="unknown stage"):
        settings.realizations.of("bank")
    assert [s.name for s in settings.adaptive.scenarios] == list(
        default_cfg["adaptive"]["scenarios"]
    )
    faint = settings.adaptive.scenario("faint")
    assert faint.sequence == "random" and faint.start_arcsec is None
    with pytest.raises(KeyError, match="faint_aperture"):
        settings.adaptive.scenario("missing")


def test_tls_files_and_a_null_scan(default_cfg, tmp_path):
    cfg = copy.deepcopy(default_cfg)
    files = {}
    for key in ("ca_file", "cert_file", "key_file"):
        files[key] = str(tmp_path / f"{key}.pem")
        Path(files[key]).write_text("x")
    cfg["sweep"]["security"] = files
    cfg["magnitude_scan"] = None
    settings = S.parse_settings(cfg)
    assert settings.sweep.security == S.TlsFiles(**files)
    assert settings.magnitude_scan is None


_RAW_ACCESS = re.compile(r"\bcfg\b|\bconfig\[|\.cfg\b|\bspec\[")


# Writes a configuration file for one's own instrument: it makes the mapping it writes.
_WRITES_CONFIGURATION = {Path("pipeline", "instrument", "system_file.py")}


def test_no_raw_configuration_below_the_settings_layer():
    """Outside curvao.config (which reads, validates and parses the mapping) and the writer
    of instrument files, the package takes settings: no ``cfg`` name, ``config[...]`` or
    scenario ``spec[...]`` anywhere."""
    package = REPO / "src" / "curvao"
    found = [
        f"{path.relative_to(REPO)}:{n}: {line.strip()}"
        for path in sorted(package.rglob("*.py"))
        if path.relative_to(package).parts[0] != "config"
        and path.relative_to(package) not in _WRITES_CONFIGURATION
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if _RAW_ACCESS.search(line)
    ]
    assert not found, "raw configuration access:\n" + "\n".join(found)
