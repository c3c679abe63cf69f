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
#: Small values are ordinary (a script's cos(pi/2) r is 6e-17): only those whose squared
#: reciprocals would overflow (subnormals and the like) are refused.
FLOAT_RANGE = (1e-100, 1e15)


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


#: Type tags pydantic puts into the location of a union member's error (not keys).
_TYPE_TAGS = ("float", "int", "str", "bool", "none")


def _is_type_tag(part: str) -> bool:
    return part in _TYPE_TAGS or "[" in part or "-" in part


def _format_loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _is_type_tag(part) or part in (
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


def _known_keys(model, loc: tuple) -> list[str]:
    """The field names of the model at ``loc``'s parent (walking nested models, lists and
    unions of models); [] where it is not a model."""
    import typing

    from pydantic import BaseModel

    def models(annotation):
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            return [annotation]
        return [m for arg in typing.get_args(annotation) for m in models(arg)]

    current = [model]
    for part in loc[:-1]:
        if isinstance(part, int) or _is_type_tag(str(part)):
            continue
        fields = [m.model_fields[part] for m in current if part in m.model_fields]
        if fields:  # else a union member's tag (a maneuver's kind): the members stay
            current = [m for f in fields for m in models(f.annotation)]
    return sorted({name for m in current for name in m.model_fields})


def pydantic_problems(err: ValidationError, model=None) -> list[tuple[str, str]]:
    """One (key, reason) per key of a pydantic error; with the validated ``model`` class an
    unknown key names its nearest known one."""
    import difflib

    problems: dict[str, str] = {}
    for item in err.errors():
        key = _format_loc(tuple(item["loc"]))
        if item["type"] == "extra_forbidden":
            reason = "unknown key"
            if model is not None:
                loc = tuple(item["loc"])
                near = difflib.get_close_matches(str(loc[-1]), _known_keys(model, loc), 1, 0.6)
                if near:
                    reason += f" (did you mean '{near[0]}'?)"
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
        # Unions report once per member: one line per key, its members' reasons joined.
        if key not in problems:
            problems[key] = reason
        elif reason not in problems[key]:
            problems[key] += f"; or: {reason}"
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
