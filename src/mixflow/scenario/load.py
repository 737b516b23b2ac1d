"""Reading a scenario: files checked before they are read, TOML parsed, the schema applied, problems reported one
line each naming the file, the field and the problem."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ValidationError

from mixflow.errors import ScenarioError
from mixflow.scenario.checks import route_problems, semantic_problems
from mixflow.scenario.schema import MAX_PROBLEMS, Scenario

# --------------------------------------------------------------------------- loading


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _unwrap(tp):
    """The model / list / dict inside an annotation (Annotated, Optional and unions unwrapped)."""
    import types
    import typing

    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def keys_at(loc: tuple) -> list[str]:
    """The keys the schema allows in the table at ``loc`` (for "did you mean")."""
    import typing

    tp = Scenario
    for part in loc:
        tp = _unwrap(tp)
        origin = typing.get_origin(tp)
        if origin is list and isinstance(part, int):
            tp = typing.get_args(tp)[0]
        elif origin is dict:
            tp = typing.get_args(tp)[1]
        elif isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            tp = tp.model_fields[part].annotation
        else:
            return []
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    return []


def _did_you_mean(loc: tuple) -> str:
    import difflib

    key = str(loc[-1])
    allowed = keys_at(loc[:-1])
    if not allowed:
        return ""
    close = [k for k in allowed if k.startswith(key) or key.startswith(k)]  # a unit or suffix left out
    if not close:
        close = difflib.get_close_matches(key, allowed, n=3, cutoff=0.6)  # a typo
    if close:
        return " (did you mean " + " or ".join(repr(k) for k in close[:3]) + "?)"
    return " (allowed: " + ", ".join(allowed) + ")"


def _pydantic_problem(err: dict) -> tuple[str, str]:
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    typ = err["type"]
    if typ == "missing":
        return _loc(loc), "missing required key"
    if typ == "extra_forbidden":
        return _loc(loc), "unknown key" + _did_you_mean(loc)
    if typ == "finite_number":
        return _loc(loc), "must be a finite number (NaN or inf given)"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if typ in ("float_type", "int_type", "string_type", "list_type", "dict_type", "bool_type", "model_type"):
        if not isinstance(inp, dict | list):
            shown = repr(inp)
            msg = f"{msg} (got {type(inp).__name__} {shown if len(shown) <= 40 else shown[:37] + '...'})"
    return _loc(loc), msg


def _capped(problems: list[tuple[str, str]]) -> list[tuple[str, str]]:
    if len(problems) <= MAX_PROBLEMS:
        return problems
    return problems[: MAX_PROBLEMS - 1] + [("...", f"and {len(problems) - MAX_PROBLEMS + 1} more problems")]


def _count_points(data: dict) -> int:
    """Points of every demand profile and inline demand (before validation: anything may be there)."""
    n = 0
    profiles = data.get("profiles") if isinstance(data, dict) else None
    if isinstance(profiles, dict):
        for p in profiles.values():
            if isinstance(p, dict) and isinstance(p.get("times_s"), list):
                n += len(p["times_s"])
    demand = data.get("demand") if isinstance(data, dict) else None
    if isinstance(demand, list):
        for d in demand:
            if isinstance(d, dict) and isinstance(d.get("times_s"), list):
                n += len(d["times_s"])
    return n


def parse_scenario(data: dict, *, source: str = "<scenario>", limits=None) -> Scenario:
    """Validate a scenario given as a dict (as read from TOML); raise :class:`ScenarioError`.

    Every problem is reported at once (schema first; the checks that need a valid schema --
    names, ramps, routes, controls, size -- when it is). Warnings (:class:`ScenarioWarning`)
    go through :mod:`warnings`. ``limits`` (:class:`mixflow.limits.Limits`) bounds the size.
    """
    from mixflow.limits import Limits

    limits = limits or Limits()
    if not isinstance(data, dict):
        raise ScenarioError(source, "(top level)", "a scenario is a table of tables")
    points = _count_points(data)
    if points > limits.profile_points and not limits.allow_large:
        raise ScenarioError(
            source,
            "profiles",
            f"{points} demand points in all; the limit is {limits.profile_points} (--allow-large to load anyway)",
        )
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(source, problems=_capped([_pydantic_problem(e) for e in exc.errors()])) from None
    except RecursionError:
        raise ScenarioError(source, "(top level)", "nested too deeply") from None
    from mixflow.limits import scenario_problems

    problems = semantic_problems(sc)
    if problems:  # what the size is without the routes (a lower bound) is worth saying too
        problems += [p for p in scenario_problems(sc, [], limits) if p not in problems]
    else:
        from mixflow.model.topology import RouteSearchTooLarge, kept_routes, od_routes

        try:
            routes = kept_routes(sc)
        except RouteSearchTooLarge as exc:
            raise ScenarioError(source, "routes", str(exc)) from None
        problems = route_problems(sc, od_routes(routes), source) + scenario_problems(sc, routes, limits)
    if problems:
        raise ScenarioError(source, problems=_capped(problems))
    return sc


def prescan(text: str, max_parts: int) -> tuple[int, int] | None:
    """(line, parts) of the first TOML key with more than ``max_parts`` dotted parts, or None.

    tomllib's time grows with the square of a key's parts (20,000 parts: seconds; more: minutes),
    so keys are measured first, in one linear pass: outside strings and comments, a run of
    bare-key and number characters with two or more dots, or one dot after a letter, is a key.
    Parts are counted per key, not per line: ``=``, ``,``, brackets and braces end one (an inline
    array of tables holds many short keys on one line).
    """
    import re

    token = re.compile(r"[A-Za-z0-9_\-+:.]+")
    i, n, line, dots = 0, len(text), 1, 0
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            dots = 0
            i += 1
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif c in "\"'":
            if text.startswith(c * 3, i):
                j = i + 3
                while True:
                    j = text.find(c * 3, j)
                    if j < 0:
                        return None  # unterminated: tomllib says so
                    k = j
                    while c == '"' and k > i + 3 and text[k - 1] == "\\":
                        k -= 1
                    if (j - k) % 2 == 0:
                        break
                    j += 1
                line += text.count("\n", i, j)
                dots = 0
                i = j + 3
            else:
                j = i + 1
                while j < n and text[j] != c and text[j] != "\n":
                    j += 2 if (c == '"' and text[j] == "\\") else 1
                i = j + 1
        else:
            m = token.match(text, i)
            if m is None:
                if c in "=,{}[]":
                    dots = 0  # a key ends here: the next one (an inline table's, an array's) counts from zero
                i += 1
                continue
            tok = m.group(0)
            k = tok.count(".")
            if k == 1 and (tok[0].isdigit() or tok[0] in "+-"):
                k = 0  # a float or a time
            dots += k
            if dots + 1 > max_parts:
                return line, dots + 1
            i = m.end()
    return None


def _packaged_hint(path: Path) -> str:
    """For a missing file: the scenarios that come with mixflow, which the command line takes by name."""
    try:
        import mixflow.scenarios

        names = mixflow.scenarios.names()
    except (ImportError, OSError):
        return ""
    return f" (nor a scenario that comes with mixflow: {', '.join(names)}; `mixflow scenarios` lists them)"


def _file_kind(mode: int) -> str | None:
    """What a file that is not a regular file is, in words (None for a regular file)."""
    import stat

    kinds = [
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ]
    if stat.S_ISREG(mode):
        return None
    return next((word for test, word in kinds if test(mode)), "not a regular file")


def _read_regular_file(path: Path, src: str, limits) -> bytes:
    """The bytes of a regular file of at most ``limits.file_bytes`` (unless ``allow_large``), checked before reading.

    Anything else is refused before a byte is read: a FIFO would block, a device (``/dev/zero``) never ends,
    and a large (or sparse) file would be read whole before its size were known.
    """
    import os

    too_big = (
        "{:.3g} MiB; the limit for a scenario file is "
        f"{limits.file_bytes / 2**20:.3g} MiB (--allow-large to load anyway)"
    )
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ScenarioError(src, "(file)", f"no such file{_packaged_hint(path)}") from None
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror}") from None
    kind = _file_kind(st.st_mode)
    if kind is not None:
        raise ScenarioError(src, "(file)", f"is {kind}, not a scenario file (a regular file is needed)")
    if st.st_size > limits.file_bytes and not limits.allow_large:
        raise ScenarioError(src, "(file)", too_big.format(st.st_size / 2**20))
    cap = None if limits.allow_large else limits.file_bytes + 1
    try:
        # O_NONBLOCK: should the file have been replaced by a FIFO since the stat, opening it does not block
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if _file_kind(os.fstat(f.fileno()).st_mode) is not None:
                raise ScenarioError(src, "(file)", "is not a regular file (it changed while being opened)")
            raw = f.read() if cap is None else f.read(cap)
    except FileNotFoundError:
        raise ScenarioError(src, "(file)", f"no such file{_packaged_hint(path)}") from None
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror}") from None
    if cap is not None and len(raw) >= cap:
        raise ScenarioError(src, "(file)", too_big.format(len(raw) / 2**20) + " (it grew while being read)")
    return raw


def load_scenario(path: str | Path, *, limits=None) -> Scenario:
    """Read and validate a scenario TOML file (a UTF-8 byte-order mark is allowed)."""
    from mixflow.limits import Limits

    limits = limits or Limits()
    path = Path(path)
    src = str(path)
    raw = _read_regular_file(path, src, limits)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ScenarioError(src, "(file)", "not UTF-8 text") from None
    long_key = prescan(text, limits.key_parts)
    if long_key is not None:
        raise ScenarioError(
            src, "(toml)", f"line {long_key[0]}: a key of more than {limits.key_parts} dotted parts ({long_key[1]}+)"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(src, "(toml)", f"invalid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(src, "(toml)", "arrays or tables nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        msg = str(exc).split(";")[0]
        raise ScenarioError(src, "(toml)", f"invalid value: {msg}") from None
    return parse_scenario(data, source=src, limits=limits)


def scenario_to_dict(sc: Scenario) -> dict:
    return sc.model_dump(mode="python", exclude_none=True)


def scenario_to_toml(sc: Scenario) -> str:
    import tomli_w

    return tomli_w.dumps(scenario_to_dict(sc))
