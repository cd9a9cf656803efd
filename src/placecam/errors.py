"""The one error family of placecam: every message names the file, the record and the problem."""

from __future__ import annotations

from pathlib import Path


class PlacecamError(Exception):
    """Base class of every error placecam raises on bad input or a failed stage."""

    def __init__(self, message: str, path: str | Path | None = None, record: object = None):
        self.path = None if path is None else str(path)
        self.record = record
        where = []
        if self.path is not None:
            where.append(self.path)
        if record is not None:
            where.append(record if isinstance(record, str) else f"record {record}")
        prefix = ": ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class InputError(PlacecamError):
    """A file or table given by the user is malformed or inconsistent."""


class StageError(PlacecamError):
    """A pipeline stage could not produce its output."""
