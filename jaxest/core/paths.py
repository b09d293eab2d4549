"""Dotted paths into PyTrees of NamedTuples and dicts (e.g. ``"biped.contact.c_cont"``).

Tuned parameter files name the model parameters they scale by such paths; the tuner
(:mod:`tuning.params`) and the pipeline that applies a file (:mod:`jaxest.pipeline`) share
these two functions.
"""

from __future__ import annotations

from typing import Any, Mapping

from jaxest.core.types import PyTree


def get_path(tree: PyTree, path: str) -> Any:
    """The leaf at a dotted path of NamedTuple fields / dict keys, e.g. ``"biped.robot.m"``.

    Raises ValueError naming the path and the missing part."""
    for name in path.split("."):
        try:
            tree = tree[name] if isinstance(tree, Mapping) else getattr(tree, name)
        except (KeyError, AttributeError, TypeError):
            raise ValueError(f"parameter path {path!r}: nothing named {name!r} there") from None
    return tree


def set_path(tree: PyTree, path: str, value: Any) -> PyTree:
    """A copy of ``tree`` with the leaf at ``path`` replaced by ``value``."""
    head, _, rest = path.partition(".")
    child = tree[head] if isinstance(tree, Mapping) else getattr(tree, head)
    new = value if not rest else set_path(child, rest, value)
    if isinstance(tree, Mapping):
        return {**tree, head: new}
    return tree._replace(**{head: new})
