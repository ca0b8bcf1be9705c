"""The in-process YAML cache (hil.config.read_yaml): same answers as parsing afresh, never shared state."""

from __future__ import annotations

import yaml

from hil.config import load_plant_config, read_yaml


def test_cached_reads_are_independent_copies(tmp_path):
    f = tmp_path / "plant.yaml"
    f.write_text("motor: {rs_ohm: 0.5}\nlist: [1, {a: 2}]\n")
    first = read_yaml(f)
    first["motor"]["rs_ohm"] = 99.0
    first["list"][1]["a"] = 7
    assert read_yaml(f) == yaml.safe_load(f.read_text()) == {"motor": {"rs_ohm": 0.5}, "list": [1, {"a": 2}]}


def test_a_changed_file_is_read_again(tmp_path):
    f = tmp_path / "plant.yaml"
    f.write_text("motor: {rs_ohm: 0.5}\n")
    assert load_plant_config(f).motor.rs_ohm == 0.5
    f.write_text("motor: {rs_ohm: 0.61}\n")  # same size, same second: the cache is keyed by content
    assert load_plant_config(f).motor.rs_ohm == 0.61
