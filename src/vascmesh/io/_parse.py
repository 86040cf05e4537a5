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


def check_points(path, positions, radii, lines=None, element: str = "point") -> None:
    """Refuse coordinates and radii that are not finite or exceed the sane bounds.

    Parameters
    ----------
    path : the file (for the message).
    positions : (N, 3) coordinates; radii : (N,) radii (or None), in the file's unit.
    lines : (N,) 1-based file line of each point, for line-oriented formats.
    element : what a point is called in the message when ``lines`` is None
        (``"point"``, ``"node"``, ``"vertex"``).

    Raises
    ------
    ReadError : naming the line (or element), the value and the limit
        (``max_coordinate_mm``, ``max_radius_mm``, :mod:`vascmesh.limits`).
    """
    import numpy as np

    from vascmesh import limits
    from vascmesh.errors import ReadError

    lim = limits.current()
    checks = [(np.asarray(positions, dtype=float).reshape(-1, 3), "coordinate", lim.max_coordinate_mm,
               "max_coordinate_mm")]
    if radii is not None:
        checks.append((np.asarray(radii, dtype=float).reshape(-1, 1), "radius", lim.max_radius_mm, "max_radius_mm"))
    for values, what, top, name in checks:
        if values.size == 0:
            continue
        finite = np.isfinite(values).all(axis=1)
        large = np.zeros(values.shape[0], dtype=bool)
        large[finite] = np.abs(values[finite]).max(axis=1) > top
        bad = np.flatnonzero(~finite | large)
        if not bad.size:
            continue
        k = int(bad[0])
        shown = values[k].tolist() if values.shape[1] > 1 else float(values[k, 0])
        if not finite[k]:
            message = f"{what} is not a finite number (NaN or inf): {shown}"
        else:
            message = (f"{what} {shown} is beyond the limit {name} = {top:g} (in the file's unit; "
                       f"{limits.how_to_raise(name)})")
        if lines is not None:
            raise ReadError(path, message, line=int(lines[k]))
        raise ReadError(path, message, element=f"{element} {k}")


_EXACT = 2.0**53  # every integer of smaller magnitude is exact in a float64


def exact_integers(path, values, rows, numbers, column: int, name: str):
    """Integer column ``column`` of a parsed table as exact int64 values.

    ``values`` are the floats numpy parsed; integers of magnitude >= 2^53 lose digits as
    floats (2^63 - 1 and 2^63 become the same number), so those rows are parsed again
    from their text.  Beyond the int64 range is an error naming the line.

    Parameters
    ----------
    rows : the data lines (str) or token lists the table was parsed from.
    numbers : (n,) 1-based file line of each row.
    """
    import numpy as np

    from vascmesh.errors import ReadError

    values = np.asarray(values, dtype=np.float64)
    big = np.flatnonzero(np.abs(values) >= _EXACT)
    out = np.zeros(values.shape[0], dtype=np.int64)
    small = np.abs(values) < _EXACT
    out[small] = values[small].astype(np.int64)
    for k in big:  # only the rare rows with huge ids, one Python int each
        row = rows[k]
        token = (row.split() if isinstance(row, str) else row)[column]
        try:
            exact = int(token)
        except ValueError:
            try:
                exact = int(float(token))
            except (ValueError, OverflowError):
                raise ReadError(path, f"{name} {token!r} is not an integer", line=int(numbers[k])) from None
        if not -(2**63) + 1 <= exact <= 2**63 - 1:
            raise ReadError(path, f"{name} {token} is beyond the 64-bit integer range", line=int(numbers[k]))
        out[k] = exact
    return out
