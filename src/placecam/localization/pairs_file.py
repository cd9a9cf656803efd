"""Pairs files a user brings as the coarse prior: query image -> map images, best first.

Two layouts are read, told apart by their separator:

* hloc's (``pairs-query-netvlad10.txt``): ``query_name db_name`` per line, space separated,
  most similar first;
* kapture-localization's pairsfile (``kapture_compute_image_pairs.py``):
  ``query_image, map_image, score`` per line (``#`` comments), comma separated; the score
  orders the pairs of a query (highest first).

Names are image paths relative to each dataset's ``sensors/records_data`` (as both tools write
them). A file is read as UTF-8 (a byte-order mark ignored); a score must be a finite number.
Every name is checked against the query and the map before any localization starts.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import InputError


def read_pairs(path: str | Path) -> dict[str, list[tuple[str, float]]]:
    """``query name -> [(map name, score), ...]`` best first; hloc pairs get the score
    ``1 / (1 + rank)``. Malformed lines are errors naming the file and the line."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()  # a BOM is not a name
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"could not read the pairs file: {exc}", path) from exc
    out: dict[str, list[tuple[str, float]]] = {}
    seen: set[tuple[str, str]] = set()
    for n, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        q, m, score = _pair(line, path, n)
        if (q, m) in seen:
            continue
        seen.add((q, m))
        out.setdefault(q, []).append((m, score))
    if not out:
        raise InputError("the pairs file holds no pairs", path)
    for q, lst in out.items():
        if all(s is None for _, s in lst):
            out[q] = [(m, 1.0 / (1 + r)) for r, (m, _) in enumerate(lst)]
        elif any(s is None for _, s in lst):
            raise InputError(f"the pairs of {q} have a score on some lines and none on others",
                             path)
        else:
            out[q] = sorted(((m, float(s)) for m, s in lst), key=lambda t: -t[1])
    return out


def _pair(line: str, path: Path, n: int) -> tuple[str, str, float | None]:
    if "," in line:
        row = [v.strip() for v in line.split(",")]
        if len(row) not in (2, 3) or not all(row[:2]):
            raise InputError(f"expected 'query_image, map_image[, score]', got {len(row)} fields",
                             path, f"line {n}")
        if len(row) == 2:
            return row[0], row[1], None
        try:
            score = float(row[2])
        except ValueError:
            raise InputError(f"score {row[2]!r} is not a number", path, f"line {n}") from None
        if not math.isfinite(score):  # one NaN would make every prior of its query NaN
            raise InputError(f"score {row[2]!r} is not a finite number", path, f"line {n}")
        return row[0], row[1], score
    row = line.split()
    if len(row) != 2:
        raise InputError(f"expected 'query_name db_name' (hloc) or 'query_image, map_image, "
                         f"score' (kapture), got {len(row)} fields", path, f"line {n}")
    return row[0], row[1], None


def resolve_pairs(pairs: dict[str, list[tuple[str, float]]], query_names: set[str],
                  map_names: set[str], path: Path) -> dict[str, list[tuple[str, float]]]:
    """The pairs with each name resolved to the query's or the maps' own
    (:class:`placecam.data.names.NameIndex`: ``query/FL/1.jpg`` or ``./FL/1.jpg`` as hloc
    writes them is ``FL/1.jpg``), then checked (:func:`check_pairs`)."""
    from ..data.names import NameIndex

    qi, mi = NameIndex(query_names), NameIndex(map_names, "map image")
    out: dict[str, list[tuple[str, float]]] = {}
    for q, lst in pairs.items():
        key = qi.resolve(q, path) or q
        out.setdefault(key, []).extend((mi.resolve(m, path) or m, sc) for m, sc in lst)
    check_pairs(out, query_names, map_names, path)
    return out


def check_pairs(pairs: dict[str, list[tuple[str, float]]], query_names: set[str],
                map_names: set[str], path: Path) -> None:
    """Every query name of the pairs is a query image and every map name a map image."""
    for what, names, known in (
            ("query images", set(pairs), query_names),
            ("map images", {m for lst in pairs.values() for m, _ in lst}, map_names)):
        missing = sorted(names - known)
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise InputError(f"{len(missing)} {what} named here are not in the "
                             f"{'query' if what.startswith('query') else 'maps'}: "
                             f"{', '.join(missing[:3])}{more}", path)
