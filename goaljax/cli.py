"""argparse generated from the config dataclasses (one flag per field, defaults in --help)."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import typing

from goaljax.config import BaselinesConfig, Config, DDPGConfig, EnvConfig, GoalConfig, RunConfig
from goaljax.recipes import table

SECTIONS = (("env", EnvConfig), ("ddpg", DDPGConfig), ("run", RunConfig), ("goal", GoalConfig),
            ("baselines", BaselinesConfig))


@functools.cache
def _hints(cls) -> dict:
    # resolving the string annotations is slow (a sweep's plan parses hundreds of argvs)
    return typing.get_type_hints(cls)


def field_kind(cls, f) -> type:
    """The value type of config field ``f`` of ``cls`` (int, float, str or bool; Optional unwrapped)."""
    t = _hints(cls)[f.name]
    base = [a for a in typing.get_args(t) if a is not type(None)]
    return base[0] if base else t


def add_flags(g, cls, section: str | None = None) -> None:
    """One flag per field of config dataclass ``cls`` on parser or group ``g`` (bools as
    --x/--no-x); with ``section``, each lands in ``section.field`` of the namespace."""
    for f in dataclasses.fields(cls):
        kind = field_kind(cls, f)
        help_ = f.metadata["help"]
        if f.metadata.get("recipe"):  # the per-task values, from the one recipe table
            help_ += f"; recipes: {table(f.name)}"
        kw = {"default": f.default, "help": help_}
        if section is not None:
            kw["dest"] = f"{section}.{f.name}"
        if kind is bool:
            g.add_argument(f"--{f.name}", action=argparse.BooleanOptionalAction, **kw)
        else:
            g.add_argument(f"--{f.name}", type=kind, metavar=kind.__name__.upper(), **kw)


def build_parser(prog: str = "python -m goaljax.train") -> argparse.ArgumentParser:
    # no abbreviations: which flags were given (parse) must be read off argv exactly
    p = argparse.ArgumentParser(prog=prog, formatter_class=argparse.ArgumentDefaultsHelpFormatter, allow_abbrev=False,
                                description="Train GoAL, DDPG+HER, DDPG, DDPG+Demo, goalGAIL or DQfD on a goaljax task.")
    for section, cls in SECTIONS:
        add_flags(p.add_argument_group(section), cls, section)
    return p


def parse(argv=None) -> tuple[Config, set[str]]:
    """Config from the command line, and the names of the flags given explicitly."""
    p = build_parser()
    ns = p.parse_args(argv)
    given = {a.split("=")[0][2:] for a in (argv or []) if a.startswith("--")}
    parts = {}
    for section, cls in SECTIONS:
        parts[section] = cls(**{f.name: getattr(ns, f"{section}.{f.name}") for f in dataclasses.fields(cls)})
    return Config(**parts), given
