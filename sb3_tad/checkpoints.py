"""Checkpoints that survive crashes: atomic ``save`` and a clear error on a corrupt ``load``.

SB3 writes a model's zip in place, so a crash mid-save leaves a truncated file where the last good
checkpoint was. :class:`AtomicCheckpointMixin` writes to a temporary file beside the target and
moves it over with ``os.replace`` (atomic on POSIX and Windows), and turns the zip/pickle errors of
a damaged file into one ``ValueError`` that names the file.
"""

from __future__ import annotations

import io
import os
import pathlib
import pickle
import zipfile
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

# What a truncated or overwritten zip raises inside SB3's loader.
_CORRUPT_ERRORS = (zipfile.BadZipFile, EOFError, pickle.UnpicklingError, KeyError, AssertionError)


def _zip_path(path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    return path if path.suffix == ".zip" else path.with_suffix(".zip")  # SB3 appends .zip the same way


def _check_archive(path: pathlib.Path) -> None:
    """Raise ``ValueError`` unless ``path`` is a complete zip whose members pass their CRC checks."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise ValueError(f"corrupt checkpoint {str(path)!r}: not a complete zip archive (truncated or overwritten?): {err}") from err
    if bad is not None:
        raise ValueError(f"corrupt checkpoint {str(path)!r}: member {bad!r} fails its CRC check")


class AtomicCheckpointMixin:
    """Mix into an SB3 algorithm (before the algorithm class) for atomic saves and clear load errors."""

    def save(self, path: str | os.PathLike | io.BufferedIOBase, *args: Any, **kwargs: Any) -> None:
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, *args, **kwargs)  # type: ignore[misc]
        target = _zip_path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        try:
            super().save(tmp, *args, **kwargs)  # type: ignore[misc]
            os.replace(tmp, target)
        finally:
            if tmp.exists():
                tmp.unlink()

    @classmethod
    def load(cls, path: str | os.PathLike | io.BufferedIOBase, *args: Any, **kwargs: Any) -> BaseAlgorithm:
        if not isinstance(path, io.BufferedIOBase):
            target = pathlib.Path(path)
            if not target.exists() and _zip_path(target).exists():
                target = _zip_path(target)
            if not target.exists():
                raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
            _check_archive(target)
            path = target
        try:
            return super().load(path, *args, **kwargs)  # type: ignore[misc]
        except _CORRUPT_ERRORS as err:
            raise ValueError(f"corrupt checkpoint {str(path)!r}: {type(err).__name__}: {err}") from err
