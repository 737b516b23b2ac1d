"""SUMO plain-XML text, shared by the calibration network and the plant's network."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["attrs", "element_list"]


def attrs(d: dict) -> str:
    """``key="value"`` pairs in the dict's order."""
    return " ".join(f'{k}="{v}"' for k, v in d.items())


def element_list(root: str, tag: str, rows: Iterable[dict], extra: dict | None = None) -> str:
    """``<root>`` holding one empty ``<tag .../>`` per row (each with ``extra`` appended), as text."""
    tail = {} if extra is None else extra
    lines = [f"<{root}>"] + [f"    <{tag} {attrs(r | tail)}/>" for r in rows] + [f"</{root}>\n"]
    return "\n".join(lines)
