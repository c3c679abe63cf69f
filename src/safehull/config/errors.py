"""Problems in a scenario file as one line each, key: reason: the error, pydantic's errors
turned into keys, values outside the range a computation can take."""

from __future__ import annotations

import json
import math

from pydantic import ValidationError

from safehull._textio import shorten

#: At most this many problems are printed; the rest are counted ("and K more").
MAX_PROBLEM_LINES = 30


#: Values quoted in messages are cut to this many characters.
MAX_SHOWN_CHARS = 80


#: Magnitudes a float of the scenario may have (or be exactly 0): beyond them squares,
#: products and reciprocals in the formulas leave float64's range or lose all precision.
FLOAT_RANGE = (1e-15, 1e15)


#: Integers beyond 2**53 are not carried exactly by float64.
MAX_INT = 2**53


class ScenarioError(ValueError):
    """A scenario file is wrong. ``problems`` holds ``(key, reason)`` pairs.

    Its message has one line per problem, at most ``MAX_PROBLEM_LINES`` of them (then a
    line "and K more problems"); keys and reasons are cut to a bounded length.
    """

    def __init__(self, problems: list[tuple[str, str]], source: str = "scenario"):
        self.problems = problems
        self.source = source = shorten(source, 200)
        lines = [
            f"{source}: {shorten(key, 120)}: {shorten(reason, 400)}"
            for key, reason in problems[:MAX_PROBLEM_LINES]
        ]
        if len(problems) > MAX_PROBLEM_LINES:
            lines.append(f"{source}: and {len(problems) - MAX_PROBLEM_LINES} more problems")
        super().__init__("\n".join(lines))


def _format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in (
            "move",
            "velocity_ramp",
            "weave",
            "morph",
            "rotate",
            "float",
            "str",
            "list[union[float,str]]",
            "list[float]",
            "list[list[float]]",
            "list[constrained-float]",
        ):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def pydantic_problems(err: ValidationError) -> list[tuple[str, str]]:
    problems: dict[str, str] = {}
    for item in err.errors():
        key = _format_loc(tuple(item["loc"]))
        if item["type"] == "extra_forbidden":
            reason = "unknown key"
        elif item["type"] == "missing":
            reason = "required key is missing"
        else:
            value = item.get("input")
            shown = None
            if isinstance(value, int | float | str | bool):
                try:
                    shown = shorten(json.dumps(value))
                except ValueError:  # an integer too long to print
                    shown = "a very long integer"
            if isinstance(value, float) and not math.isfinite(value):
                shown = str(value)
            reason = item["msg"] + (f" (got {shown})" if shown is not None else "")
        # Unions report once per member; keep the first reason per key.
        problems.setdefault(key, reason)
    return list(problems.items())


def range_problems(data, key: str = "") -> list[tuple[str, str]]:
    """Numbers of a validated config that float64 cannot carry through the formulas."""
    out = []
    if isinstance(data, dict):
        for k, v in data.items():
            out += range_problems(v, f"{key}.{k}" if key else str(k))
    elif isinstance(data, list | tuple):
        for idx, v in enumerate(data):
            out += range_problems(v, f"{key}[{idx}]")
    elif isinstance(data, bool):
        pass
    elif isinstance(data, int):
        if abs(data) > MAX_INT:
            out.append((key, f"= {shorten(str(data), 30)} is beyond 2^53 in magnitude"))
    elif isinstance(data, float) and data != 0.0:
        low, high = FLOAT_RANGE
        if not low <= abs(data) <= high:
            out.append(
                (
                    key,
                    f"= {data:.3g} is outside the magnitudes safehull computes with "
                    f"({low:g} to {high:g}, or 0)",
                )
            )
    return out
