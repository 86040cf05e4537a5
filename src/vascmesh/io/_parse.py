"""Shared by the text readers: naming the token that is not a number, after numpy refused a table."""

from __future__ import annotations

from collections.abc import Iterable


def first_non_number(rows: Iterable[Iterable[str]]) -> tuple[int, int, str] | None:
    """``(row index, column index, token)`` of the first token ``float`` rejects, or ``None``.

    Only the error path calls this (a Python loop over tokens), to name the culprit's line.
    """
    for k, row in enumerate(rows):
        for c, token in enumerate(row):
            try:
                float(token)
            except ValueError:
                return k, c, token
    return None
