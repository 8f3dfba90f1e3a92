"""The hireps file format, with no knowledge of what it stores: `hireps.io` and the classes' ``save`` use it.

An object's state is ``(meta, arrays)``: a JSON-able dict and named numpy arrays (its ``to_state()``). A file
is one ``.npz`` written with ``allow_pickle=False``: the arrays (optionally under a key prefix) and the key
``meta``, a 0-d unicode array holding the JSON document ``{"kind": ..., **meta, "format": "hireps",
"version": 1}``. Besides packing and unpacking that, this module checks what every reader needs checked
(format name, version, dtypes, dimensions, finiteness, bit-generator names) and writes files atomically.

It imports nothing of hireps, so every module may import it: the classes save themselves through it without
importing `hireps.io` (which imports them).
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FORMAT = "hireps"
FORMAT_VERSION = 1
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")

Array = NDArray[Any]
State = tuple[dict[str, Any], dict[str, Array]]


def pack(
    kind: str, meta: Mapping[str, Any], arrays: Mapping[str, Array], prefix: str = ""
) -> dict[str, Array]:
    """The arrays of a file holding the state ``(meta, arrays)`` of a ``kind``: arrays under ``prefix``."""
    out = {f"{prefix}{key}": np.asarray(value) for key, value in arrays.items()}
    document = {"kind": kind, **meta, "format": FORMAT, "version": FORMAT_VERSION}
    out["meta"] = np.array(json.dumps(document))
    return out


def unpack(arrays: Mapping[str, Array]) -> tuple[str, dict[str, Any], dict[str, Array]]:
    """(kind, meta, arrays) of what `pack` wrote (``meta`` without kind, format and version, ``arrays``
    without ``meta``); ``ValueError`` unless it is a hireps document of this version."""
    rest = dict(arrays)
    try:
        meta = json.loads(str(rest.pop("meta")[()]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"no valid hireps metadata ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError("not a hireps file")
    if meta.get("version") != FORMAT_VERSION:
        raise ValueError(f"format version {meta.get('version')!r}, this hireps reads {FORMAT_VERSION}")
    kind = meta.pop("kind", None)
    del meta["format"], meta["version"]
    if not isinstance(kind, str):
        raise ValueError(f"unknown kind {kind!r}")
    return kind, meta, rest


def write_npz_atomic(path: str | os.PathLike[str], arrays: Mapping[str, Array]) -> None:
    """Write ``arrays`` to ``path`` as an ``.npz`` (no pickle) atomically: temp file, fsync, rename.

    ``path`` holds either its previous content or the complete new file, never a partial one.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, allow_pickle=False, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def read_npz(path: str | os.PathLike[str]) -> dict[str, Array]:
    """Every array of an ``.npz`` file, read with ``allow_pickle=False``; ``ValueError`` if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{path}: not a readable hireps file ({exc})") from exc


def save(path: str | os.PathLike[str], kind: str, state: State, prefix: str = "") -> None:
    """Write the state of a ``kind`` to ``path`` (atomically); `hireps.load` reads it."""
    meta, arrays = state
    write_npz_atomic(path, pack(kind, meta, arrays, prefix))


# ------------------------------------------------------------------------------------------------
# What from_state methods check
# ------------------------------------------------------------------------------------------------


def float_array(arrays: Mapping[str, Array], key: str, ndim: int) -> NDArray[np.float64]:
    """``arrays[key]``, which must be a finite float64 array of ``ndim`` dimensions (``ValueError``)."""
    value = arrays[key]
    if value.dtype != np.float64 or value.ndim != ndim:
        raise ValueError(f"{key} must be a {ndim}-d float64 array, got {value.dtype} {value.shape}")
    if not np.all(np.isfinite(value)):
        raise ValueError(f"{key} contains NaN or inf")
    return value


def sub(arrays: Mapping[str, Array], prefix: str) -> dict[str, Array]:
    """The arrays under ``prefix`` (e.g. ``"policy/"``), with the prefix removed."""
    return {key[len(prefix) :]: value for key, value in arrays.items() if key.startswith(prefix)}


def prefixed(prefix: str, arrays: Mapping[str, Array]) -> dict[str, Array]:
    """``arrays`` with every key under ``prefix``: the inverse of `sub`."""
    return {f"{prefix}{key}": value for key, value in arrays.items()}


@contextmanager
def within(where: str) -> Iterator[None]:
    """Prefix the message of a ``ValueError`` or ``KeyError`` raised inside with ``where``."""
    try:
        yield
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from exc


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """JSON-able name and state of ``rng``'s bit generator; `restore_generator` inverts it."""
    bit_generator = rng.bit_generator
    return {"bit_generator": type(bit_generator).__name__, "state": bit_generator.state}


def restore_generator(meta: Mapping[str, Any]) -> np.random.Generator:
    """The generator `generator_state` described; ``ValueError`` for a bit generator numpy does not ship."""
    name = meta["bit_generator"]
    if name not in BIT_GENERATORS:
        raise ValueError(f"unknown bit generator {name!r}")
    bit_generator = getattr(np.random, name)()
    bit_generator.state = meta["state"]
    return np.random.Generator(bit_generator)
