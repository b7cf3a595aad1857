"""A copy of a config dataclass with some nested fields set by dotted name (test helper)."""

from __future__ import annotations

import copy


def with_fields(config, settings: dict, sep: str = "."):
    """A deep copy of `config` with each `a<sep>b<sep>c: value` of `settings` set."""
    c = copy.deepcopy(config)
    for dotted, value in settings.items():
        *path, last = dotted.split(sep)
        node = c
        for p in path:
            node = getattr(node, p)
        setattr(node, last, value)
    return c
