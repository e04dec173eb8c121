"""Checkpoints that survive crashes: atomic ``save`` and a clear error on a corrupt ``load``.

SB3 writes a model's zip in place, so a crash mid-save leaves a truncated file where the last good
checkpoint was. :class:`AtomicCheckpointMixin` writes to a temporary file beside the target and
moves it over with ``os.replace`` (atomic on POSIX and Windows), and turns the zip/pickle errors of
a damaged file into one ``ValueError`` that names the file. A complete checkpoint of another
algorithm (say a SAC zip given to ``TAD.load``) is named as such, from the policy class it saved,
before SB3's loader tries to build it.
"""

from __future__ import annotations

import base64
import contextlib
import importlib
import io
import json
import os
import pathlib
import pickle
import pickletools
import zipfile
from collections.abc import Iterator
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


def _saved_data(path: pathlib.Path) -> dict[str, Any] | None:
    """The JSON ``data`` member of an SB3 zip, unparsed beyond JSON; None when the archive has none readable."""
    try:
        with zipfile.ZipFile(path) as archive:
            return json.loads(archive.read("data"))
    except (KeyError, ValueError, zipfile.BadZipFile, OSError):
        return None


def saved_policy_class(path: pathlib.Path) -> tuple[str, str] | None:
    """``(module, qualname)`` of the policy class a complete SB3 zip saved, read without importing it.

    None when the archive has no readable ``data`` member or its ``policy_class`` entry is not a pickled class
    reference (the caller then leaves the judgement to SB3's loader).
    """
    data = _saved_data(path)
    try:
        payload = base64.b64decode(data["policy_class"][":serialized:"])  # type: ignore[index]
        strings = [arg for op, arg, _ in pickletools.genops(payload) if isinstance(arg, str)]
    except (KeyError, TypeError, ValueError, zipfile.BadZipFile, OSError):
        return None
    # A class pickles by reference as its module and qualified name (the last two strings before STACK_GLOBAL).
    if len(strings) < 2:
        return None
    return strings[-2], strings[-1]


def saved_settings(path: Any, keys: tuple[str, ...]) -> dict[str, Any]:
    """The plain-dict entries ``keys`` of a complete SB3 zip's ``data`` (those it has), read without loading it; an
    empty dict for a stream or an unreadable archive (SB3's loader then reports it)."""
    if isinstance(path, io.BufferedIOBase):
        return {}
    target = pathlib.Path(path)
    data = _saved_data(target if target.exists() else _zip_path(target)) or {}
    return {k: data[k] for k in keys if isinstance(data.get(k), dict)}


def _check_policy_class(cls: type, path: pathlib.Path) -> None:
    """Raise ``ValueError`` when the zip holds a policy class that ``cls`` cannot use (another algorithm's file)."""
    saved = saved_policy_class(path)
    expected = {policy for policy in getattr(cls, "policy_aliases", {}).values()}
    if saved is None or not expected:
        return
    module, name = saved
    for policy in expected:
        if (policy.__module__, policy.__qualname__) == (module, name):
            return
    try:
        saved_class = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return  # not importable here: SB3's loader reports that itself
    if not isinstance(saved_class, type) or issubclass(saved_class, tuple(expected)):
        return  # a subclass of one of this algorithm's policies (or not a class: left to SB3)
    wanted = " or ".join(sorted({f"{p.__module__}.{p.__qualname__}" for p in expected}))
    raise ValueError(
        f"{str(path)!r} is a complete checkpoint of another algorithm, not of {cls.__name__}: it holds the policy "
        f"{module}.{name}, while {cls.__name__} expects {wanted}; load it with the class that saved it "
        "(e.g. stable_baselines3.SAC.load for a SACPolicy)"
    )


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[pathlib.Path]:
    """A temporary sibling path of ``target`` to write; moved over ``target`` (``os.replace``: atomic on POSIX and
    Windows) when the block succeeds, removed when it raises. Readers see the old file or the new one, never half."""
    target = pathlib.Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_json(path: str | os.PathLike, data: Any, indent: int | None = 1) -> None:
    """``json.dumps(data)`` written to ``path`` atomically (:func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=indent))


class AtomicCheckpointMixin:
    """Mix into an SB3 algorithm (before the algorithm class) for atomic saves and clear load errors."""

    def save(self, path: str | os.PathLike | io.BufferedIOBase, *args: Any, **kwargs: Any) -> None:
        if isinstance(path, io.BufferedIOBase):
            return super().save(path, *args, **kwargs)  # type: ignore[misc]
        with atomic_path(_zip_path(path)) as tmp:  # its ".tmp" suffix keeps SB3 from appending ".zip"
            super().save(tmp, *args, **kwargs)  # type: ignore[misc]

    @classmethod
    def load(cls, path: str | os.PathLike | io.BufferedIOBase, *args: Any, **kwargs: Any) -> BaseAlgorithm:
        if not isinstance(path, io.BufferedIOBase):
            target = pathlib.Path(path)
            if not target.exists() and _zip_path(target).exists():
                target = _zip_path(target)
            if not target.exists():
                raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
            _check_archive(target)
            _check_policy_class(cls, target)
            path = target
        try:
            return super().load(path, *args, **kwargs)  # type: ignore[misc]
        except _CORRUPT_ERRORS as err:
            raise ValueError(f"corrupt checkpoint {str(path)!r}: {type(err).__name__}: {err}") from err
