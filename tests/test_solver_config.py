"""The layered SolverConfig: sections that partition the fields, flat and sectioned access that agree,
saved configs of either version read back through `migrate`, and the command-line options generated
from the sections. References: the field lists themselves, and a flat table built by hand."""

from __future__ import annotations

import dataclasses

import pytest

from slide import presets
from slide.reach_avoid.config import SECTIONS, SolverConfig, field_names
from slide.reach_avoid.config_io import config_from_dict, migrate, parse_field, resolve_field


def test_sections_partition_the_fields_and_flat_reads_are_the_sections():
    per_section = [f.name for cls in SECTIONS.values() for f in dataclasses.fields(cls)]
    assert len(per_section) == len(set(per_section)) == len(field_names()) - 2  # seed and device on top
    cfg = SolverConfig.paper()
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            assert getattr(cfg, f.name) == getattr(getattr(cfg, section), f.name), f.name
    assert cfg.flat() == {name: getattr(cfg, name) for name in field_names()}
    with pytest.raises(AttributeError, match="no field 'hiden'"):
        _ = cfg.hiden


def test_flat_and_sectioned_construction_agree_and_replace_takes_either():
    flat = SolverConfig(hidden=64, n_envs=32, gamma_end=0.95, seed=4)
    by_section = SolverConfig(
        seed=4,
        networks={"hidden": 64},
        collection=dataclasses.replace(SolverConfig().collection, n_envs=32),
        backup={"gamma_end": 0.95},
    )
    assert flat == by_section and hash(flat) == hash(by_section)
    assert dataclasses.replace(flat, hidden=8).networks.hidden == 8 and flat.networks.hidden == 64
    with pytest.raises(ValueError, match=r"unknown SolverConfig fields \['hiden'\]"):
        SolverConfig(hiden=3)
    with pytest.raises(ValueError, match=r"tau must be in \(0\.0, 1\.0\]"):
        SolverConfig(tau=0.0)
    with pytest.raises(ValueError, match="batch_size and learning_starts must not exceed buffer_size"):
        SolverConfig(buffer_size=10, batch_size=20, learning_starts=0)


def test_a_flat_version_1_config_and_its_sectioned_form_read_back_equal():
    quick = presets.preset("quick")
    v1 = {name: getattr(quick, name) for name in field_names()}  # how checkpoints saved it before the sections
    v1 |= {"greedy_actor_weight": 0.0, "greedy_actor_rows": 32}  # a removed option at its off value, and its tuning
    assert config_from_dict(v1) == quick
    saved = quick.to_dict()
    assert saved["version"] == 2 and set(saved) == {"version", "seed", "device", *SECTIONS}
    assert config_from_dict(saved) == quick and migrate(v1)["networks"] == saved["networks"]
    with pytest.raises(ValueError, match="option select_robot=True was removed"):
        config_from_dict({**v1, "select_robot": True}, source="old.pt")
    with pytest.raises(ValueError, match=r"old\.pt: solver config version 3 is newer"):
        migrate({**saved, "version": 3}, source="old.pt")
    with pytest.raises(ValueError, match=r"unknown SolverConfig fields \['networks\.n_envs'\]"):
        migrate({**saved, "networks": {**saved["networks"], "n_envs": 4}})


def test_set_takes_a_field_or_section_field_and_names_the_right_section():
    assert resolve_field("backup.gamma_end") == resolve_field("gamma_end") == "gamma_end"
    assert parse_field("backup.gamma_end", "0.95") == 0.95 and resolve_field("seed") == "seed"
    with pytest.raises(ValueError, match="n_envs is in section 'collection', not 'networks'"):
        resolve_field("networks.n_envs")
    with pytest.raises(ValueError, match="unknown SolverConfig field 'networks'"):
        resolve_field("networks")
    assert presets.parse_settings(["networks.hidden=8", "n_envs=4"]) == {"hidden": 8, "n_envs": 4}


def test_a_toml_file_by_section_or_flat_gives_the_same_config(tmp_path):
    by_section = tmp_path / "a.toml"
    by_section.write_text("seed = 2\n[networks]\nhidden = 64\n[backup]\ngamma_end = 0.95\nterminal_margin = 0.1\n")
    flat = tmp_path / "b.toml"
    flat.write_text("seed = 2\nhidden = 64\ngamma_end = 0.95\nterminal_margin = 0.1\n")
    a, b = presets.solver_config("quick", by_section), presets.solver_config("quick", flat)
    assert a == b == dataclasses.replace(presets.QUICK, seed=2, hidden=64, gamma_end=0.95, terminal_margin=0.1)
    wrong = tmp_path / "c.toml"
    wrong.write_text("[networks]\nn_envs = 4\n")
    with pytest.raises(ValueError, match="c.toml: n_envs is in section 'collection'"):
        presets.solver_config("quick", wrong)


def test_every_section_field_has_a_generated_option_that_is_a_set():
    from comparisons.cli.main import build_parser

    parser = build_parser()
    for command in ("train-policy", "sweep"):
        sub = parser._subparsers._group_actions[0].choices[command]  # argparse keeps them here
        sub = sub.complete() if hasattr(sub, "complete") else sub
        options = {o for a in sub._actions for o in a.option_strings}
        want = {f"--{s}.{f.name}" for s, cls in SECTIONS.items() for f in dataclasses.fields(cls)}
        assert want <= options, sorted(want - options)
    a = parser.parse_args(
        [
            "train-policy",
            "--method",
            "robust-ra",
            "--networks.hidden",
            "8",
            "--set",
            "n_envs=4",
            "--backup.gamma_end",
            "0.9",
        ]
    )
    assert a.settings == ["networks.hidden=8", "n_envs=4", "backup.gamma_end=0.9"]
    assert presets.parse_settings(a.settings) == {"hidden": 8, "n_envs": 4, "gamma_end": 0.9}
