"""Image names as other tools write them, resolved to a dataset's: hloc and kapture-localization
name an image by its path relative to whatever folder they were given (``query/FL/000012.jpg``,
``./FL/000012.jpg``, or the bare file name ``000012.jpg``), placecam by the kapture record name
relative to the dataset's image root (``FL/000012.jpg``)."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from ..errors import InputError


class NameIndex:
    """Resolve a name to one of ``names``: the exact name, else the name after its leading
    folders (relative to a folder above the image root), else the one name that ends with it
    (a file name without its camera folder); several such names are an error."""

    def __init__(self, names: Iterable[str], what: str = "query image"):
        self.names = set(names)
        self.what = what
        self.by_suffix: dict[str, list[str]] = {}
        for name in self.names:
            parts = name.split("/")
            for k in range(1, len(parts)):
                self.by_suffix.setdefault("/".join(parts[k:]), []).append(name)

    def resolve(self, name: str, source: str | Path) -> str | None:
        """The dataset's name of ``name`` (None: none); an ambiguous suffix names ``source``."""
        name = name.strip().removeprefix("./")
        if name in self.names:
            return name
        parts = name.split("/")
        for k in range(1, len(parts)):  # a name relative to a folder above the image root
            if "/".join(parts[k:]) in self.names:
                return "/".join(parts[k:])
        hits = self.by_suffix.get(name, [])
        if len(hits) > 1:
            raise InputError(
                f"image name {name!r} is ambiguous: {len(hits)} {self.what} paths end with it "
                f"({', '.join(sorted(hits)[:3])}, ...); write the path relative to the image "
                "root (hloc: prepend_camera_name, or the full name)", source)
        return hits[0] if hits else None
