"""Reading solver settings: saved configs of every version (`migrate`, `config_from_dict`) and one
field's value from the command line or a TOML file (`resolve_field`, `parse_field`)."""

from __future__ import annotations

import dataclasses
from typing import Any, cast

from .config import CONFIG_VERSION, SECTION_OF, SECTIONS, TOP_FIELDS, SolverConfig, field_names

__all__ = ["migrate", "config_from_dict", "resolve_field", "parse_field"]


# Options measured and not adopted (see the research log), with their off values, in version-1 (flat)
# configs. The switches decide; the rest only tuned a switch and are dropped whatever their value.
_REMOVED_IN_V1: dict[str, Any] = {
    "greedy_actor_weight": 0.0,
    "select_robot": False,
    "ema_robot": 0.0,
    "deploy_ema": False,
    "ema_robot_acts": False,
}
_REMOVED_TUNING_V1 = ("greedy_actor_rows", "greedy_actor_grid", "greedy_actor_gap", "select_envs")
_LAST_WITH_REMOVED = "aed821e"  # the last commit whose solver has them


def _from_v1(flat: dict, source: str) -> dict:
    """A flat (version 1) config as a version-2 one: removed options dropped at their off values."""
    d = dict(flat)
    for name in _REMOVED_TUNING_V1:
        d.pop(name, None)
    for name, off in _REMOVED_IN_V1.items():
        if name in d and d.pop(name) != off:
            raise ValueError(
                f"{source}: option {name}={flat[name]!r} was removed (measured, not "
                f"adopted); this code cannot reproduce it: use a checkout at commit {_LAST_WITH_REMOVED} or earlier"
            )
    unknown = sorted(set(d) - set(SECTION_OF))
    if unknown:
        raise ValueError(f"{source}: unknown SolverConfig fields {unknown}; valid fields: {', '.join(field_names())}")
    out: dict[str, Any] = {"version": 2, **{k: d[k] for k in TOP_FIELDS if k in d}}
    for s in SECTIONS:
        out[s] = {k: v for k, v in d.items() if SECTION_OF[k] == s}
    return out


def migrate(saved: dict, source: str = "config") -> dict:
    """Any saved config as the current version's dict (`SolverConfig.to_dict()` form), one version step
    at a time. A dict without a version is version 1 (flat) unless it has sections."""
    if not isinstance(saved, dict):
        raise ValueError(f"{source}: a solver config is a table of fields, got {type(saved).__name__}")
    version = saved.get("version", 2 if any(s in saved for s in SECTIONS) else 1)
    if version not in (1, 2):
        raise ValueError(
            f"{source}: solver config version {version!r} is newer than this code reads ({CONFIG_VERSION})"
        )
    d = _from_v1(saved, source) if version == 1 else dict(saved)
    unknown = sorted(set(d) - {"version", *TOP_FIELDS, *SECTIONS})
    for s in SECTIONS:
        if not isinstance(d.get(s, {}), dict):
            raise ValueError(f"{source}: section {s!r} must be a table of fields")
        unknown += sorted(f"{s}.{k}" for k in d.get(s, {}) if SECTION_OF.get(k) != s)
    if unknown:
        raise ValueError(f"{source}: unknown SolverConfig fields {unknown}; valid fields: {', '.join(field_names())}")
    return d


def config_from_dict(saved: dict, source: str = "config") -> SolverConfig:
    """A SolverConfig from a saved dict (a checkpoint's, a meta.json's or a TOML table's, flat or by
    section). Raises ValueError naming `source` for an unknown field or a removed option that was on."""
    d = migrate(saved, source)
    d.pop("version", None)
    return SolverConfig(**d)


_PARSERS = {"int": int, "float": float, "str": str}
_ARTICLE = {"int": "an", "float": "a", "str": "a", "bool": "a"}


def _field_type(name: str) -> str:
    section = SECTION_OF[name]
    cls = SECTIONS[section] if section else SolverConfig
    return cast(str, next(f.type for f in dataclasses.fields(cls) if f.name == name))  # annotations as text


def resolve_field(name: str, source: str = "--set") -> str:
    """'section.field' or 'field' -> the field's name, or a ValueError naming what is wrong."""
    section, dot, base = name.rpartition(".")
    if base not in SECTION_OF or base in SECTIONS:
        removed = base in _REMOVED_IN_V1 or base in _REMOVED_TUNING_V1
        hint = " (removed: measured, not adopted)" if removed else ""
        raise ValueError(
            f"{source}: unknown SolverConfig field {name!r}{hint}; valid fields: {', '.join(field_names())}"
        )
    if dot and section != SECTION_OF[base]:
        where = f"section {SECTION_OF[base]!r}" if SECTION_OF[base] else "the top level"
        raise ValueError(f"{source}: {base} is in {where}, not {section!r}")
    return base


def parse_field(name: str, value: Any, source: str = "--set") -> Any:
    """`value` (text from the command line, or a TOML value) as the type of SolverConfig field `name`
    (`field` or `section.field`; `resolve_field` gives the field's own name)."""
    name = resolve_field(name, source)
    kind = _field_type(name)
    if isinstance(value, str):
        text = value.strip()
        if kind == "bool":
            low = text.lower()
            if low not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(f"{source}: {name} takes true or false, got {value!r}")
            return low in ("true", "1", "yes")
        try:
            return int(text.replace("_", "")) if kind == "int" else _PARSERS[kind](text)
        except ValueError:
            raise ValueError(f"{source}: {name} takes {_ARTICLE[kind]} {kind}, got {value!r}") from None
    ok = {
        "bool": isinstance(value, bool),
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, (int, float)) and not isinstance(value, bool),
        "str": False,
    }[kind]
    if not ok:
        raise ValueError(f"{source}: {name} takes {_ARTICLE[kind]} {kind}, got {value!r}")
    return float(value) if kind == "float" else value
