"""Node parameters declared once: default, description, check and the bound ROS can enforce.

A `Spec` per parameter; nodes/common.declare turns it into a ParameterDescriptor (with
floating_point_range / integer_range when `bounds` is set, read_only when it is), and
`check_values` runs every spec's check. The builders (real, integer, choice, ...) keep the
messages uniform: "<name> must be <rule>, not <value>".
"""
import math
from dataclasses import dataclass

INT64_MAX = 2 ** 63 - 1


@dataclass(frozen=True)
class Spec:
    default: object
    description: str
    check: object = None          # (name, value) -> None or the reason it cannot work
    bounds: tuple = None          # (low, high) inclusive, for the ROS descriptor's range
    read_only: bool = False

    def reason(self, name, value):
        return self.check(name, value) if self.check is not None else None


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _sequence(v):
    """A list of v's items when v is an array (rclpy may give array.array), else None."""
    if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
        return None
    return list(v)


def real(default, description, low=None, open_low=False, read_only=False):
    """A finite float >= low (> low when open_low)."""
    rule = ("a number" if low is None else
            "a positive number" if (low == 0 and open_low) else
            f"a number {'>' if open_low else '>='} {low:g}")

    def check(name, v):
        ok = _is_number(v) and (low is None or (v > low if open_low else v >= low))
        return None if ok else f"{name} must be {rule}, not {v!r}"
    bounds = None if low is None else (float(low), math.inf)
    return Spec(float(default), description, check, bounds, read_only)


def integer(default, description, low=None, high=None, read_only=False):
    """An integer in [low, high]."""
    rule = ("an integer" + (f" >= {low}" if low is not None and high is None else "")
            + (f" in {low}..{high}" if low is not None and high is not None else ""))

    def check(name, v):
        ok = (isinstance(v, int) and not isinstance(v, bool)
              and (low is None or v >= low) and (high is None or v <= high))
        return None if ok else f"{name} must be {rule}, not {v!r}"
    bounds = None if low is None else (int(low), INT64_MAX if high is None else int(high))
    return Spec(int(default), description, check, bounds, read_only)


def choice(default, description, options, read_only=False):
    """One of `options` (strings, or integers: then the range low..high is ROS-enforced)."""
    words = " or ".join(map(str, options)) if len(options) == 2 else ", ".join(map(str, options))

    def check(name, v):
        ok = v in options and isinstance(v, type(default)) and not isinstance(v, bool)
        some = "one of " if len(options) > 2 else ""
        return None if ok else f"{name} must be {some}{words}, not {v!r}"
    ints = all(isinstance(o, int) for o in options)
    bounds = (min(options), max(options)) if ints else None
    return Spec(default, description, check, bounds, read_only)


def flag(default, description, read_only=False):
    def check(name, v):
        return None if isinstance(v, bool) else f"{name} must be true or false, not {v!r}"
    return Spec(bool(default), description, check, None, read_only)


def text(default, description, check=None, read_only=False):
    """A string; `check(name, value)` adds a rule (e.g. a non-empty folder path)."""
    def full(name, v):
        if not isinstance(v, str):
            return f"{name} must be a string, not {v!r}"
        return check(name, v) if check is not None else None
    return Spec(str(default), description, full, None, read_only)


def chain_list(default, description, read_only=False):
    """Distinct chain indices among 0, 1, 2."""
    def check(name, v):
        ch = _sequence(v)
        ok = (ch and all(isinstance(c, int) and not isinstance(c, bool) and c in (0, 1, 2)
                         for c in ch) and len(set(ch)) == len(ch))
        return None if ok else f"{name} must be distinct integers among 0, 1, 2, not {v!r}"
    return Spec([int(c) for c in default], description, check, None, read_only)


def reals(default, description, length, read_only=False):
    """A list of `length` finite floats."""
    def check(name, v):
        x = _sequence(v)
        ok = x is not None and len(x) == length and all(_is_number(e) for e in x)
        return None if ok else f"{name} must be {length} finite numbers, not {v!r}"
    return Spec([float(x) for x in default], description, check, None, read_only)


def non_empty(name, v):
    return None if v else f"{name} must be a folder path"


def defaults(specs):
    return {name: s.default for name, s in specs.items()}


def check_values(specs, values):
    """The first reason a value in `values` breaks its spec, or None."""
    for name, s in specs.items():
        if name in values:
            why = s.reason(name, values[name])
            if why:
                return why
    return None
