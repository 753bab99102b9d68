"""The training scripts' command line: one flag per field of their ``Args`` dataclass.

Like CleanRL's (tyro) scripts, the arguments are a dataclass whose field docstrings are the
help text, so a flag, its default and its meaning are written once.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass (what tyro shows CleanRL users)."""
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    docs = {}
    for node, nxt in zip(body, body[1:], strict=False):
        if isinstance(node, ast.AnnAssign) and isinstance(nxt, ast.Expr):
            if isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str):
                docs[node.target.id] = nxt.value.value
    return docs


def parse_args(cls: type[T], argv: list[str] | None, description: str,
               problem: Callable[[T], str] = lambda args: "") -> tuple[T, set[str]]:
    """``cls`` from the command line, and the names of the flags given explicitly.

    A ``bool`` field is a ``--flag/--no-flag`` pair; any other field's type converts its
    value. ``problem(args)`` names what is wrong with a combination of values ("" when
    nothing is): it ends the program with argparse's one-line usage error, exit code 2.
    """
    parser = argparse.ArgumentParser(description=description)
    docs, hints = field_docs(cls), typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag, kind = "--" + f.name.replace("_", "-"), hints[f.name]
        if kind not in (bool, int, float, str):
            raise TypeError(f"{cls.__name__}.{f.name}: a flag needs a bool, int, float or "
                            f"str field, not {kind}")
        helptext = f"{docs.get(f.name, '')} (default: {f.default})"
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=helptext)
        else:
            parser.add_argument(flag, type=kind, default=argparse.SUPPRESS, help=helptext)
    given = vars(parser.parse_args(argv))
    args = cls(**given)
    message = problem(args)
    if message:
        parser.error(message)
    return args, set(given)
