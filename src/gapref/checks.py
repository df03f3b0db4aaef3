"""Range checks a component declares beside its fields, answered in one sentence.

A component's config lists what each of its number fields accepts in a class attribute
``RANGES`` (field name -> :class:`Range`); :func:`check_ranges` checks a config against it and
names the bad value by its ``gapref train`` flag (``--reward-lr``: the field's tyro name, else
the field's). Imports nothing heavy, so that any component may use it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, get_type_hints

from gapref.errors import ConfigError


@dataclass(frozen=True)
class Range:
    """What a number field accepts: ``low``/``high`` bounds (None: unbounded), each included
    or not, and whether it must be finite. ``hint``: a reason added to the sentence."""

    low: float | None = None
    high: float | None = None
    low_in: bool = True
    high_in: bool = True
    finite: bool = True
    hint: str = ""

    def accepts(self, value: float) -> bool:
        if self.finite and not math.isfinite(value):
            return False
        if self.low is not None and not (value >= self.low if self.low_in else value > self.low):
            return False
        return self.high is None or (value <= self.high if self.high_in else value < self.high)

    def demand(self, integer: bool) -> str:
        """What the value must be, as the end of a sentence."""
        if self.low is not None and self.high is not None:
            lo, hi = "[" if self.low_in else "(", "]" if self.high_in else ")"
            return f"lie in {lo}{self.low:g}, {self.high:g}{hi}"
        if self.low == 0 and not self.low_in:
            return "be a positive integer" if integer else "be a positive number"
        if self.low == 0:
            return "be 0 or more"
        if self.low is not None:
            return f"be {'an integer' if integer else 'a number'} of {self.low:g} or more"
        return "be a finite number"


#: The ranges used most.
POSITIVE = Range(low=0, low_in=False)
AT_LEAST_ZERO = Range(low=0)
FRACTION = Range(low=0.0, high=1.0)


def _flags(cls: type) -> dict[str, str]:
    extras = get_type_hints(cls, include_extras=True)
    out = {}
    for field in dataclasses.fields(cls):
        name = field.name
        for meta in getattr(extras[field.name], "__metadata__", ()):
            if getattr(meta, "name", None):
                name = str(meta.name)
        out[field.name] = "--" + name.replace("_", "-")
    return out


def flag_of(config: Any, field: str) -> str:
    """The ``gapref train`` flag of ``config``'s ``field`` (``--reward-lr``)."""
    return _flags(type(config))[field]


def check_ranges(config: Any, ranges: Mapping[str, Range] | None = None) -> None:
    """ConfigError (one sentence, naming the flag) for the first field of ``config`` outside
    its range in ``ranges`` (default: the config's ``RANGES``); None values are left alone."""
    for field, accepted in (ranges if ranges is not None else config.RANGES).items():
        value = getattr(config, field)
        if value is None or accepted.accepts(value):
            continue
        integer = isinstance(value, int) and not isinstance(value, bool)
        hint = f" ({accepted.hint})" if accepted.hint else ""
        raise ConfigError(
            f"{flag_of(config, field)} {value} is not accepted; it must "
            f"{accepted.demand(integer)}{hint}."
        )
