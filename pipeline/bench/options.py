"""The values of the benches' list options (`--packs 1,8,32`, `--workers 0,2`, `--task
all`, `--precision float32,tf32`, `--backend cpu,gpu`, `--graphs on,off`), checked before
any work; a bad value raises OptionError naming the option."""

from __future__ import annotations


class OptionError(ValueError):
    """A bench option's value is not one it takes; `option` names it."""

    def __init__(self, message: str, option: str) -> None:
        super().__init__(message)
        self.option = option


def int_list(text: str, option: str, low: int = 1) -> list[int]:
    """Comma-separated integers, each >= `low`."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise OptionError(f"{text!r} is not a comma-separated list of integers",
                          option) from None
    if any(v < low for v in values):
        raise OptionError(f"values must be >= {low}", option)
    return values


def process_counts(text: str, option: str) -> list[int]:
    """Comma-separated process counts: 0 (none) or at least 2 (one worker would only add
    its round trip)."""
    values = int_list(text, option, low=0)
    if not values or 1 in values:
        raise OptionError(f"{text!r}: give 0 or counts >= 2, comma-separated", option)
    return list(dict.fromkeys(values))


def config_tasks(config: str, text: str, option: str = "--task") -> list[str]:
    """The tasks of `text` (a comma-separated list, or all), each one with jobs in the
    config; OptionError (on `--config` for a bad config) otherwise."""
    from pipeline.config import ConfigError, expand, load_config

    try:
        in_config = list(dict.fromkeys(j.task for j in expand(load_config(config))))
    except ConfigError as e:
        raise OptionError(str(e), "--config") from None
    return task_list(text, in_config, option, f" with jobs in {config!r}")


def task_list(text: str, valid: list[str] | tuple[str, ...], option: str = "--task",
              where: str = "") -> list[str]:
    """The tasks of `text` (a comma-separated list, or all), each one of `valid`;
    OptionError otherwise (`where` says what makes a task valid, e.g. " with jobs in ...")."""
    names = list(valid) if text.strip() == "all" else [t.strip() for t in text.split(",")
                                                       if t.strip()]
    wrong = [t for t in names if t not in valid]
    if wrong or not names:
        raise OptionError(f"{', '.join(map(repr, wrong)) or 'no task'}: not a task{where}; "
                          f"valid: {', '.join(valid)} or all", option)
    return list(dict.fromkeys(names))


def precision_list(text: str, device: str, option: str = "--precision") -> list[str]:
    """Comma-separated learner precisions (`workers.precisions.PRECISIONS`), each once; tf32
    only on a CUDA device. Empty: [] (the config's own setting)."""
    from workers.precisions import PRECISIONS

    values = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    wrong = [v for v in values if v not in PRECISIONS]
    if wrong:
        raise OptionError(f"{', '.join(map(repr, wrong))}: not a precision; valid: "
                          f"{', '.join(PRECISIONS)}, comma-separated", option)
    if "tf32" in values and not device.startswith("cuda"):
        raise OptionError(f"tf32 needs a CUDA device (--device cuda), not {device!r}", option)
    return values


ENGINE_NAMES = ("cpu", "gpu")  # the backend setting: MuJoCo C, MuJoCo Warp


def engine_list(text: str, option: str = "--backend") -> list[str]:
    """Comma-separated physics engines (cpu, gpu), at least one, each once; gpu only where
    MuJoCo Warp is installed."""
    engines = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    wrong = [v for v in engines if v not in ENGINE_NAMES] or ([] if engines else [""])
    if wrong:
        raise OptionError(f"{wrong[0]!r} is not cpu or gpu (or both: cpu,gpu)", option)
    if "gpu" in engines:
        from tasks.backend_gpu import warp_available

        if not warp_available():
            raise OptionError("gpu (MuJoCo Warp) is not installed here: pip install -e "
                              "'.[gpu]', or --backend cpu", option)
    return engines


def graph_list(text: str, device: str, option: str = "--graphs") -> list[bool]:
    """Comma-separated on / off, each once, at least one: the update (and the step's
    forward) replayed as CUDA graphs or launched kernel by kernel (`workers.update_graph`);
    on only on a CUDA device."""
    values = list(dict.fromkeys(v.strip() for v in text.split(",") if v.strip()))
    wrong = [v for v in values if v not in ("on", "off")] or ([] if values else [""])
    if wrong:
        raise OptionError(f"{wrong[0]!r} is not on or off (or both: on,off)", option)
    if "on" in values and not device.startswith("cuda"):
        raise OptionError(f"on needs a CUDA device (--device cuda), not {device!r}; "
                          "the CPU runs kernel by kernel: --graphs off", option)
    return [v == "on" for v in values]
