"""Reading scenario files: shipped names or paths, ``base =`` inheritance, ``--set``
overrides (list elements too), and the resolved scenario written back as TOML."""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from safehull._textio import shorten
from safehull.config.errors import ScenarioError
from safehull.config.schema import ScenarioConfig

#: Largest scenario file read.
MAX_FILE_BYTES = 4 * 2**20


_KEY_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_-]*)((?:\[\d+\])*)$")


def set_override(data: dict, dotted: str, value: Any) -> None:
    """Set ``data['a']['b'] = value`` for ``dotted = 'a.b'``, creating tables; list
    elements by index: ``leaders.maneuver[2].end`` (the element must exist).

    Raises
    ------
    ScenarioError
        A malformed key, an index past the end of its list, or a step into a value that
        is neither a table nor a list.
    """
    steps: list[str | int] = []
    for part in dotted.split("."):
        match = _KEY_PART.match(part)
        if match is None:
            raise ScenarioError([(shorten(dotted), "not a key (like a.b or a.b[2].c)")], "--set")
        steps.append(match.group(1))
        steps += [int(k) for k in re.findall(r"\[(\d+)\]", match.group(2))]
    node: Any = data
    for here, step in enumerate(steps):
        last = here == len(steps) - 1
        where = shorten(dotted)
        if isinstance(step, int):
            if not isinstance(node, list) or step >= len(node):
                size = len(node) if isinstance(node, list) else 0
                why = f"no element [{step}] (the list has {size})"
                raise ScenarioError([(where, why)], "--set")
            if last:
                node[step] = value
                return
            node = node[step]
            continue
        if not isinstance(node, dict):
            raise ScenarioError([(where, f"'{step}' is inside a value, not a table")], "--set")
        if last:
            node[step] = value
            return
        nxt = node.get(step)
        if not isinstance(nxt, dict | list):
            nxt = {}
            node[step] = nxt
        node = nxt


def _merge(base: dict, top: dict) -> dict:
    """``top`` over ``base``: tables merge key by key, anything else (lists too) replaces."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


#: Chains of ``base`` deeper than this are refused (a cycle, most likely).
MAX_BASE_DEPTH = 8


def resolve_bases(data: dict, source: str, directory: Path | None, depth: int = 0) -> dict:
    """The scenario ``data`` with its ``base`` (and theirs) merged underneath.

    ``base = "paper-ecbf"`` names a shipped scenario or a file (relative to ``directory``,
    the folder of the file that names it); this file's tables override its keys.
    """
    if "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str):
        raise ScenarioError([("base", "must be a scenario name or a file path")], source)
    if depth >= MAX_BASE_DEPTH:
        raise ScenarioError([("base", f"more than {MAX_BASE_DEPTH} levels (a cycle?)")], source)
    target = base
    if directory is not None and looks_like_path(base) and not Path(base).is_absolute():
        target = str(directory / base)
    text, base_source = read_source(target)
    try:
        parent = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError([("base", f"{shorten(base)}: invalid TOML: {exc}")], source) from None
    where = Path(base_source).parent if looks_like_path(base_source) else None
    parent = resolve_bases(parent, base_source, where, depth + 1)
    return _merge(parent, data)


def resolved_toml(config: ScenarioConfig) -> str:
    """The validated scenario as TOML, every default written out: what actually ran.

    Parsing it gives the same configuration, so a stored run can be re-run bit for bit.
    """
    import tomli_w

    return tomli_w.dumps(config.model_dump(mode="python", exclude_none=True))


def shipped_scenarios() -> dict[str, str]:
    """Names and descriptions of the scenarios shipped with safehull."""
    out = {}
    files = resources.files("safehull.scenarios").iterdir()
    for item in sorted(files, key=lambda p: p.name.removesuffix(".toml")):
        if item.name.endswith(".toml"):
            data = tomllib.loads(item.read_text())
            out[item.name[:-5]] = str(data.get("description", "")).strip()
    return out


def looks_like_path(text: str) -> bool:
    return "/" in text or "\\" in text or text.endswith(".toml") or text.startswith(".")


def read_source(path_or_name: str | Path) -> tuple[str, str]:
    """The text of a scenario file, or of a shipped scenario given by its bare name.

    Anything that looks like a path (a separator, a ``.toml`` ending, a leading dot) must
    be a readable file: it never falls back to a shipped scenario of the same name.
    """
    name = str(path_or_name)
    path = Path(name)
    if isinstance(path_or_name, Path) or looks_like_path(name) or path.exists():
        if path.is_dir():
            raise ScenarioError([("(file)", "is a directory, not a scenario file")], name)
        if not path.is_file():
            hint = ""
            stem = path.name.removesuffix(".toml")
            if resources.files("safehull.scenarios").joinpath(f"{stem}.toml").is_file():
                hint = f" (for the shipped scenario, give its name: '{stem}')"
            raise ScenarioError([("(file)", f"no such file{hint}")], name)
        try:
            size = path.stat().st_size
            if size > MAX_FILE_BYTES:
                raise ScenarioError(
                    [("(file)", f"{size} bytes; a scenario file is at most {MAX_FILE_BYTES}")],
                    name,
                )
            raw = path.read_bytes()
        except OSError as exc:
            raise ScenarioError([("(file)", f"cannot read it: {exc.strerror}")], name) from None
        try:
            return raw.decode("utf-8"), name
        except UnicodeDecodeError as exc:
            raise ScenarioError(
                [("(file)", f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})")],
                name,
            ) from None
    res = resources.files("safehull.scenarios").joinpath(f"{name}.toml")
    if name and res.is_file():
        return res.read_text(), name
    known = ", ".join(shipped_scenarios())
    raise ScenarioError(
        [("(file)", f"no file or shipped scenario named '{shorten(name)}' (shipped: {known})")],
        name,
    )
