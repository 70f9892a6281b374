"""The parameter table, the YAML file and overrides."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from conftest import ROOT
from ms_speed_planner.config import (PlannerConfig, default_config_path, load_config, parameter_specs,
                                     parse_override, read_parameter_file)
from ms_speed_planner.errors import ConfigError

pytestmark = pytest.mark.unit

YAML = ROOT / "config" / "ms_speed_planner.yaml"


def test_yaml_declares_every_parameter_once_with_the_defaults():
    values = read_parameter_file(YAML)
    names = [f.name for f in parameter_specs()]
    assert sorted(values) == sorted(names)
    assert load_config(YAML) == PlannerConfig()
    assert default_config_path().resolve() == YAML.resolve() or default_config_path().name == YAML.name


def test_yaml_floats_are_written_as_floats():
    raw = yaml.safe_load(YAML.read_text())["/**"]["ros__parameters"]
    for f in parameter_specs():
        expected = {"float": float, "int": int, "str": str, "bool": bool}[f.type if isinstance(f.type, str) else f.type.__name__]
        assert type(raw[f.name]) is expected, f.name


def test_every_parameter_has_a_description_and_a_range_or_choices():
    for f in parameter_specs():
        meta = f.metadata
        assert meta["description"].endswith("."), f.name
        assert (meta["lo"] is not None and meta["hi"] is not None) or meta["choices"] or meta["free_text"], f.name
        assert "[" in meta["description"] or meta["choices"] or f.name.endswith("_steps"), f.name


def test_overrides_are_typed_and_checked(tmp_path):
    assert parse_override("c_ms:=12.5") == ("c_ms", 12.5)
    assert parse_override("horizon_steps:=30") == ("horizon_steps", 30)
    assert load_config(YAML, {"cost": "ms"}).cost == "ms"
    with pytest.raises(ConfigError, match="name:=value"):
        parse_override("c_ms=3")
    with pytest.raises(ConfigError, match="unknown parameter 'speed'"):
        parse_override("speed:=3.0")
    with pytest.raises(ConfigError, match="needs a float"):
        parse_override("c_ms:=lots")
    with pytest.raises(ConfigError, match="unknown parameter"):
        load_config(YAML, {"bogus": 1.0})
    with pytest.raises(ConfigError, match="v_min_mps .* must be below v_max_mps"):
        PlannerConfig(v_min_mps=10.0, v_max_mps=5.0)
    with pytest.raises(ConfigError, match="type int"):
        PlannerConfig(horizon_steps=2.5)
    bad = tmp_path / "bad.yaml"
    bad.write_text("node: {}\n")
    with pytest.raises(ConfigError, match="ros__parameters"):
        read_parameter_file(bad)
    with pytest.raises(ConfigError, match="no such parameter file"):
        read_parameter_file(tmp_path / "missing.yaml")


def test_config_is_frozen():
    cfg = PlannerConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.c_ms = 3.0  # type: ignore[misc]


def test_node_docs_list_every_parameter_with_its_default():
    """docs/node.md holds the table generated from the declarations (regenerate it when one changes)."""
    from ms_speed_planner.config import parameter_table_markdown

    table = parameter_table_markdown()
    assert all(f"| `{f.name}` |" in table for f in parameter_specs())
    assert table in (ROOT / "docs" / "node.md").read_text()
