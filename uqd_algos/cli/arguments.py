"""The argument types of the ``uqd`` commands, and the task options they give.

Each type's error says what it expected (``--seed: expected an int in [0, 2**32), got -1``).
"""

from __future__ import annotations

import argparse

__all__ = [
    "DEFAULT_TASK",
    "non_negative_int",
    "positive_int",
    "seed",
    "task_option",
    "task_options",
]

DEFAULT_TASK = "arm-v0"
"""The task of a command run without ``--task``."""


def _int_type(what: str, low: int, high: int | None = None):
    """An argparse type: an int in ``[low, high)``, its error saying ``expected {what}``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < low or (high is not None and value >= high):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    parse.__name__ = what  # argparse names the type by it in its own messages
    return parse


positive_int = _int_type("a positive int", 1)
non_negative_int = _int_type("an int >= 0", 0)
seed = _int_type("an int in [0, 2**32)", 0, 2**32)


def task_option(text: str) -> tuple[str, object]:
    """An argparse type: ``KEY=VALUE``, its value read as YAML (``100`` is an int)."""
    import yaml

    key, separator, value = text.partition("=")
    if not separator or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    if not isinstance(parsed, bool | int | float | str) or parsed is None:
        parsed = value  # a YAML list or mapping is not an option value: keep the text
    return key.strip(), parsed


def task_options(args: argparse.Namespace) -> dict[str, object]:
    """The ``--task-option`` pairs as a dict (the last of a repeated key wins)."""
    return dict(getattr(args, "task_option", None) or [])
