"""The scenarios that come with mixflow, loadable from an installed package.

    >>> import mixflow.scenarios
    >>> sc = mixflow.scenarios.paper()                 # the paper's case study (Section VI)
    >>> path = mixflow.scenarios.path("corridor3")     # a file to copy as a template for your network

In a checkout these are the files under ``scenarios/`` (``paper.toml``, ``corridor3.toml`` and the
other readings of the paper in ``readings/``).
"""

from __future__ import annotations

from importlib.resources import as_file, files
from pathlib import Path

__all__ = ["names", "path", "load", "paper", "corridor3", "readings"]


def names() -> list[str]:
    """The scenarios' names: ``paper``, ``corridor3`` and ``readings/...``."""
    root = files(__name__)
    top = sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))
    sub = sorted(f"readings/{p.name[:-5]}" for p in root.joinpath("readings").iterdir() if p.name.endswith(".toml"))
    return top + sub


def path(name: str) -> Path:
    """The file of scenario ``name`` (raises ``KeyError`` for an unknown name)."""
    if name not in names():
        raise KeyError(f"no scenario {name!r} (known: {', '.join(names())})")
    with as_file(files(__name__).joinpath(f"{name}.toml")) as p:
        return Path(p)


def load(name: str):
    """The validated :class:`mixflow.scenario.Scenario` of ``name``."""
    from mixflow.scenario import load_scenario

    return load_scenario(path(name))


def paper():
    """The paper's case study, in the reading that agrees best with it (README, "Readings")."""
    return load("paper")


def corridor3():
    """Three regions along one bidirectional expressway, up to four alternative routes per OD."""
    return load("corridor3")


def readings() -> list[str]:
    """The names of the other readings of the paper."""
    return [n for n in names() if n.startswith("readings/")]
