"""Config fields that state their valid range where they are declared.

    lr: float = ranged(3e-4, gt=0)             # > 0
    gamma: float = ranged(0.95, gt=0, le=1)    # (0, 1]
    num_envs: int = ranged(1024, ge=1)         # >= 1
    hidden: tuple[int, ...] = ranged((64, 64), ge=1)  # every element >= 1
    step_cost: float = ranged(-0.1)            # signed: any finite number

`check_ranges(obj)`, called from a dataclass's ``__post_init__``, raises RangeError (a
ConfigError, itself a ValueError) for a value outside its field's range; every float is
also checked to be finite (NaN and inf are out of every range). A nested dataclass
checks its own fields only: whoever builds the outer one from a dotted path
(``set_value``, ``from_dict``) puts the path in front with RangeError.prefixed. Imports
nothing from jaxtrust, so that every layer's config can use it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import typing

RANGE = "range"  # the metadata key of a ranged field


class ConfigError(ValueError):
    """A configuration value, field, preset or stage that does not exist or does not
    fit."""


@dataclasses.dataclass(frozen=True)
class Range:
    """The valid values of a numeric field: lo/hi bounds (None: unbounded), each
    inclusive unless open; always finite."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def __contains__(self, value) -> bool:
        v = float(value)
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        return self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)

    def describe(self) -> str:
        """The rule in words, e.g. 'must be > 0', 'must be in (0, 1]', 'must be
        finite'."""
        return "must be " + self.bounds()

    def bounds(self) -> str:
        """'> 0', 'in (0, 1]', '>= 1', 'finite' (no bounds)."""
        if self.lo is None and self.hi is None:
            return "finite"
        if self.hi is None:
            return f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.lo is None:
            return f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        return (
            f"in {'(' if self.lo_open else '['}{_num(self.lo)}, "
            f"{_num(self.hi)}{')' if self.hi_open else ']'}"
        )


class RangeError(ConfigError):
    """A config value outside its field's range: ``field`` (dotted where known), the
    value and the rule."""

    def __init__(self, field: str, value, rule: str):
        self.field, self.value, self.rule = field, value, rule
        super().__init__(f"{field} = {_num(value)} is out of range: {rule}")

    def prefixed(self, prefix: str) -> RangeError:
        """The same error with `prefix` (e.g. 'trustee.ppo.') before the field's
        name."""
        return RangeError(prefix + self.field, self.value, self.rule)


def _num(x) -> str:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return repr(x)
    if isinstance(x, numbers.Integral):
        return str(int(x))
    return repr(float(x))


def ranged(default=dataclasses.MISSING, *, gt=None, ge=None, lt=None, le=None, **kw):
    """A dataclass field (``dataclasses.field(default=default, **kw)``) whose value
    (every element, for a tuple) must lie in the range gt/ge (lower bound, open/closed)
    and lt/le (upper bound); none given: any finite number (a signed quantity)."""
    if gt is not None and ge is not None or lt is not None and le is not None:
        raise TypeError("give at most one lower (gt, ge) and one upper (lt, le) bound")
    rng = Range(
        lo=gt if gt is not None else ge,
        hi=lt if lt is not None else le,
        lo_open=gt is not None,
        hi_open=lt is not None,
    )
    metadata = dict(kw.pop("metadata", None) or {}, **{RANGE: rng})
    return dataclasses.field(default=default, metadata=metadata, **kw)


def field_range(f: dataclasses.Field) -> Range | None:
    """The Range a field was declared with (None: not a ranged field)."""
    return f.metadata.get(RANGE)


@functools.cache
def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def _is_int_type(typ) -> bool:
    if typing.get_origin(typ) is tuple:
        return all(t is int for t in typing.get_args(typ) if t is not Ellipsis)
    return typ is int


def _check_number(name: str, value, rng: Range, integer: bool) -> None:
    ok = isinstance(value, numbers.Integral if integer else numbers.Real)
    if isinstance(value, bool) or not ok:
        what = "an integer" if integer else "a number"
        raise RangeError(
            name,
            value,
            f"must be {what} {rng.bounds()}"
            if rng.lo is not None or rng.hi is not None
            else f"must be a finite {what[what.index(' ') + 1 :]}",
        )
    if not math.isfinite(value):
        raise RangeError(
            name,
            value,
            "must be finite"
            + (
                f" and {rng.bounds()}"
                if rng.lo is not None or rng.hi is not None
                else ""
            ),
        )
    if value not in rng:
        raise RangeError(name, value, rng.describe())


def check_ranges(obj) -> None:
    """RangeError for the first ranged field of the dataclass `obj` whose value (or an
    element of it, named NAME[i]) is out of its range, is not finite, or is not a
    number (an integer for an int field)."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        rng = field_range(f)
        if rng is None:
            continue
        value, integer = getattr(obj, f.name), _is_int_type(hints.get(f.name))
        if isinstance(value, (tuple, list)):
            for i, x in enumerate(value):
                _check_number(f"{f.name}[{i}]", x, rng, integer)
        else:
            _check_number(f.name, value, rng, integer)
