"""Saving and loading optimisers and policies: one ``.npz`` file, arrays only, plus JSON metadata.

No pickle anywhere: files are read with ``numpy.load(allow_pickle=False)`` and the metadata with ``json``, so
a file can hold numbers and text but never code. Loading validates the format name and version, the kind of
object and every array's shape, and raises ``ValueError`` for anything else (truncated, corrupted, foreign
or hostile files).

Each class owns its state: ``obj.to_state()`` gives ``(meta, arrays)`` and ``cls.from_state(meta, arrays)``
rebuilds it (`HiREPS`, `REPS`, `VersatileHiREPS`, `HierarchicalPolicy`; `SampleBuffer` inside an
optimiser's). An optimiser's state holds everything its future depends on — hyper-parameters, policy, sample
buffer with its sampling distributions and cached densities, pending ask, history, warm start and the random
generator's state — so that a loaded optimiser continues exactly as the saved one would have (tested bit for
bit). This module only adds the file (`hireps._format`: JSON meta with format, version and kind, atomic
write, checks) and picks the class from the file's ``kind``.

Layout: the key ``meta`` is a 0-d unicode array with the JSON document; every other key is an array named by
its place (``policy/options/covs``, ``buffer/dist3/gating/priors``, ...).
"""

from __future__ import annotations

import os
from typing import Any

from . import _format
from ._format import FORMAT, FORMAT_VERSION, Array, read_npz, write_npz_atomic
from .baselines import CMAES
from .distributions import HierarchicalPolicy
from .hireps import HiREPS
from .reps import REPS
from .versatile import VersatileHiREPS

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "from_arrays",
    "load",
    "read_npz",
    "save",
    "to_arrays",
    "write_npz_atomic",
]

Saveable = HiREPS | VersatileHiREPS | HierarchicalPolicy | CMAES


# kind → (class, key prefix of its arrays in a file). Checked in this order: a subclass saves as the first
# class it is an instance of (REPS before HiREPS).
_KINDS: dict[str, tuple[type[Any], str]] = {
    "HierarchicalPolicy": (HierarchicalPolicy, "policy/"),
    "REPS": (REPS, ""),
    "HiREPS": (HiREPS, ""),
    "VersatileHiREPS": (VersatileHiREPS, "state/"),
    "CMAES": (CMAES, "cma/"),  # by replay: `hireps.baselines.CMAES.to_state`
}


def _kind_of(obj: object) -> tuple[str, str]:
    for kind, (cls, prefix) in _KINDS.items():
        if isinstance(obj, cls):
            return kind, prefix
    raise TypeError(
        f"cannot save a {type(obj).__name__}: expected HiREPS, REPS, VersatileHiREPS, CMAES or "
        "HierarchicalPolicy"
    )


def to_arrays(obj: Saveable) -> dict[str, Array]:
    """The content of :func:`save`'s file without the file: named arrays, the JSON metadata under ``meta``.

    Use it to put an optimiser into a larger ``.npz`` of your own (e.g. under a key prefix); `from_arrays`
    turns the same dictionary back into the object.
    """
    kind, prefix = _kind_of(obj)
    meta, arrays = obj.to_state()
    return _format.pack(kind, meta, arrays, prefix)


def from_arrays(arrays: dict[str, Array]) -> Saveable:
    """Rebuild what `to_arrays` described; raises ``ValueError`` for anything it did not write.

    ``arrays`` is not modified.
    """
    kind, meta, rest = _format.unpack(arrays)
    if kind not in _KINDS:
        raise ValueError(f"unknown kind {kind!r}")
    cls, prefix = _KINDS[kind]
    try:
        obj = cls.from_state(meta, _format.sub(rest, prefix) if prefix else rest)
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"inconsistent hireps file ({exc})") from exc
    assert isinstance(obj, HiREPS | VersatileHiREPS | HierarchicalPolicy | CMAES)
    return obj


def save(obj: Saveable, path: str | os.PathLike[str]) -> None:
    """Write an optimiser (`HiREPS`, `REPS`, `VersatileHiREPS`) or a `HierarchicalPolicy` to ``path``
    (an ``.npz`` file).

    The file is written to a temporary name and renamed, so ``path`` never holds a partial file.
    """
    write_npz_atomic(path, to_arrays(obj))


def load(path: str | os.PathLike[str]) -> Saveable:
    """Read what :func:`save` wrote; raises ``ValueError`` for any file it did not write."""
    arrays = read_npz(path)
    try:
        return from_arrays(arrays)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
