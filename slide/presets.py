"""Named solver settings (presets) and the `slide train-policy` command line that reproduces a config.

A run's settings are one `SolverConfig`: a preset, then the fields of a TOML file, then
`--set key=value` pairs (see `solver_config`). The command recorded in an export's meta.json is
regenerated from the final config by `command_line`: the preset's name and a `--set` for every
field that differs from it, so running it again trains the same config. Pure data and lookups.
"""

from __future__ import annotations

import os
import shlex

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI (pyproject's tomli)
    import tomli as tomllib
from dataclasses import replace
from pathlib import Path

from .paths import inside_shipped
from .reach_avoid.config import SECTIONS, SolverConfig, field_names
from .reach_avoid.config_io import parse_field, resolve_field

__all__ = [
    "PRESETS",
    "METHOD_PRESETS",
    "preset",
    "method_preset",
    "solver_config",
    "parse_settings",
    "read_toml",
    "command_line",
]

# the arm game's settings, those of the shipped policies (SolverConfig.paper), and tiny ones for tests
PAPER = SolverConfig.paper()
QUICK = SolverConfig.quick()
PRESETS: dict[str, SolverConfig] = {"paper": PAPER, "quick": QUICK}
# each learned method's default preset
METHOD_PRESETS: dict[str, str] = {"robust-ra": "paper", "marginal-ra": "paper", "slide": "paper"}


def preset(name: str) -> SolverConfig:
    """A copy of the named preset (a method's name gives that method's default)."""
    key = METHOD_PRESETS.get(name, name)
    if key not in PRESETS:
        raise ValueError(f"unknown solver preset {name!r}; choose from {', '.join([*PRESETS, *METHOD_PRESETS])}")
    return replace(PRESETS[key])


def method_preset(method: str) -> str:
    """The preset a method trains with unless told otherwise."""
    return METHOD_PRESETS.get(method, "paper")


def parse_settings(pairs: list[str]) -> dict:
    """`key=value` texts (from repeated --set; the key a field or section.field) as SolverConfig fields
    of the right types, by field name."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set takes key=value (e.g. --set backup.gamma_end=0.95), got {pair!r}")
        source = f"--set {pair}"
        out[resolve_field(key.strip(), source)] = parse_field(key.strip(), value, source=source)
    return out


def read_toml(path: str | os.PathLike) -> dict:
    """A TOML file's SolverConfig fields, type-checked, by field name: `[section]` tables of fields
    (`[networks]` then `hidden = 128`), or fields at the top level (`hidden = 128`)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no config file at {p}: pass a TOML file of SolverConfig fields (key = value)")
    try:
        table = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{p} is not valid TOML: {e}") from None
    return {resolve_field(k, str(p)): parse_field(k, v, source=str(p)) for k, v in _toml_items(table)}


def _toml_items(table: dict):
    """(name, value) of each field: `section.field` for a `[section]` table's, the key for a top-level one."""
    for k, v in table.items():
        if k in SECTIONS and isinstance(v, dict):
            yield from ((f"{k}.{kk}", vv) for kk, vv in v.items())
        else:
            yield k, v


def solver_config(
    preset_name: str, file: str | os.PathLike | None = None, settings: dict | None = None
) -> SolverConfig:
    """The preset, with the TOML file's fields, then `settings`, applied; validated."""
    cfg = preset(preset_name)
    changes = {**(read_toml(file) if file else {}), **(settings or {})}
    cfg = cfg.replace(**changes)
    cfg.validate()
    return cfg


def _text(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


# the run's options after --run-dir and --out, in order: (name, flag); each is left out when None
# (failure_buffer also when 0, its default)
_RUN_OPTIONS = (
    ("predictors", "--predictors"),
    ("failure_buffer", "--failure-buffer"),
    ("scene", "--scene"),
    ("threads", "--threads"),
)


def command_line(
    method: str, preset_name: str, cfg: SolverConfig, *, run_dir: str | os.PathLike, out: str | os.PathLike, **options
) -> str:
    """The `slide train-policy` command that trains `cfg` again: the preset and a --set for every field
    that differs from it (in field order), then the run's options: `run_dir`, `out` and any of `_RUN_OPTIONS`
    (predictors, failure_buffer, scene, threads; the thread count too: it changes the floats)."""
    unknown = sorted(set(options) - {name for name, _ in _RUN_OPTIONS})
    if unknown:
        raise TypeError(f"command_line() got unexpected keyword arguments {unknown}")
    base = preset(preset_name)
    parts = ["slide", "train-policy", "--method", method, "--preset", preset_name]
    for name in field_names():
        if getattr(cfg, name) != getattr(base, name):
            parts += ["--set", f"{name}={_text(getattr(cfg, name))}"]
    parts += ["--run-dir", str(run_dir), "--out", str(out)]
    for name, flag in _RUN_OPTIONS:
        value = options.get(name)
        if value is not None and (name != "failure_buffer" or value):
            parts += [flag, str(value)]
    if inside_shipped(out):
        parts.append("--overwrite-shipped")
    return " ".join(shlex.quote(p) for p in parts)
