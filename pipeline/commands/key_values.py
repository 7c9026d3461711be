"""`--set KEY=VALUE` options: settings given on the command line, parsed as YAML scalars
or lists (`3`, `0.5`, `Newton`, `[256, 128]`)."""

from __future__ import annotations

from typing import Any

import typer
import yaml


def parse_key_values(items: list[str], option: str = "--set") -> dict[str, Any]:
    """{key: value} of `items` ("KEY=VALUE" each); a malformed item is a usage error that
    names the option and the item."""
    values: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise typer.BadParameter(f"expected KEY=VALUE, got {item!r}", param_hint=option)
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError:
            raise typer.BadParameter(f"{item!r}: the value is not a number, word or "
                                     "list", param_hint=option) from None
        if isinstance(value, str):  # YAML 1.1 reads 1e-3 (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        values[key.strip()] = value
    return values
