"""Reading sweep files: YAML with unique keys, `extends` resolved, validated in full.

`load_config(path or name)` reads a file (a path, or a name in configs/), resolves its
`extends` chain (the package docstring says how files merge) and validates the result with
`parse_config`, which also expands every job so that per-job problems surface before any
job runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from pipeline.config.expansion import expand, merge_settings
from pipeline.config.schema import ConfigError, LoadedConfig, SweepConfig, format_validation_error
from tasks.paths import CONFIGS


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that rejects a key given twice in one mapping (else the last wins
    silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} appears twice", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _read_yaml(path: Path) -> Any:
    what = "a sweep config is a YAML file such as configs/quick.yaml"
    if path.is_dir():
        raise ConfigError(f"{path} is a folder, not a sweep config ({what})")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a text file ({what})") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read it: {e.strerror or e}") from None
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not valid YAML: {e}") from None


def _extended(raw: dict[str, Any], source: str, base_dir: Path,
              seen: tuple[Path, ...] = (), chain: list[Path] | None = None) -> dict[str, Any]:
    """`raw` with its `extends: BASE` resolved: BASE's mapping (itself resolved), then this
    file's keys on top. `overrides` are appended after BASE's (so this file's win), and
    `defaults` and `grid` merge key by key; every other key replaces BASE's."""
    if "extends" not in raw:
        return raw
    target = raw["extends"]
    if not isinstance(target, str) or not target:
        raise ConfigError(f"{source}: extends: expected the name or path of a sweep config, "
                          f"got {target!r}")
    # Beside the extending file first, then a name in configs/; never the working directory.
    candidates = [base_dir / target, base_dir / f"{target}.yaml", CONFIGS / target,
                  CONFIGS / f"{target}.yaml"]
    found = [c for c in candidates if c.is_file()]
    if not found:
        known = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.yaml")))
        raise ConfigError(f"{source}: extends: sweep config {target!r} not found beside the "
                          f"file ({base_dir}) or in configs/ (which has: {known})")
    path = found[0].resolve()
    if chain is not None:
        chain.append(path)
    if path in seen:
        chain = " -> ".join(str(p) for p in (*seen, path))
        raise ConfigError(f"{source}: extends: a cycle ({chain})")
    base = _read_yaml(path)
    if not isinstance(base, dict):
        raise ConfigError(f"{path}: a sweep config must be a mapping, got {type(base).__name__}")
    base = _extended(base, str(path), path.parent, (*seen, path), chain)
    # A child never inherits its base's name or description: they would mislabel it.
    merged = {k: v for k, v in base.items() if k not in ("name", "description")}
    for key, value in raw.items():
        if key == "extends":
            continue
        if key == "overrides" and isinstance(value, list):
            merged[key] = list(base.get(key) or []) + value
        elif key in ("defaults", "grid") and isinstance(value, dict) \
                and isinstance(base.get(key), dict):
            merged[key] = merge_settings(base[key], value)
        else:
            merged[key] = value
    return merged


def parse_config(raw: Any, source: str = "<config>", name: str | None = None,
                 base_dir: Path | None = None) -> LoadedConfig:
    """Validate a parsed YAML mapping and resolve every job (all cross-field checks).
    `extends` is looked up beside the file (base_dir), then in configs/."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: a sweep config must be a mapping, got {type(raw).__name__}")
    raw = _extended(raw, source, base_dir or CONFIGS, ())
    try:
        config = SweepConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, source)) from None
    loaded = LoadedConfig(config=config, name=config.name or name or "sweep", path=None, raw=raw)
    try:
        expand(loaded)  # every stage: catches per-job problems before anything runs
    except ConfigError as e:
        raise ConfigError(f"{source}: invalid sweep config:\n  {e}") from None
    return loaded


def resolve_config_path(config: str | Path) -> Path:
    """A path, or a bare name of a file in configs/ (`quick` -> configs/quick.yaml)."""
    path = Path(config)
    if path.exists():
        return path
    for candidate in (CONFIGS / path, CONFIGS / f"{path}.yaml"):
        if candidate.is_file():
            return candidate
    known = ", ".join(sorted(p.stem for p in CONFIGS.glob("*.yaml")))
    raise ConfigError(f"sweep config {str(config)!r} not found (configs/ has: {known})")


def load_config(config: str | Path) -> LoadedConfig:
    """Read and validate a sweep file (a path or a name in configs/)."""
    path = resolve_config_path(config)
    raw = _read_yaml(path)
    chain: list[Path] = []
    if isinstance(raw, dict) and "extends" in raw:  # a file that extends itself is a cycle
        raw = _extended(raw, str(path), path.parent, (path.resolve(),), chain)
    loaded = parse_config(raw, source=str(path), name=path.stem, base_dir=path.parent)
    return LoadedConfig(config=loaded.config, name=loaded.name, path=path.resolve(),
                        raw=loaded.raw, extends=tuple(str(p) for p in chain))
