"""Finished trials on disk, one ``.npz`` each, so that a resumed run never repeats a finished trial.

Trials are deterministic given their job (method configuration, settings, trial index and seed), so a
trial needs no checkpoint inside it: `stored_trial` runs ``func(job)`` and saves the result dataclass to
``DIR/{method}-{trial}.npz`` (temp file, fsync, rename: `hireps.io.write_npz_atomic`); when that file
already holds the result of the same job it is returned instead. The trial runs under
`runner.lock_trial`, so a resumed run waits for a worker that an interrupted run left behind.

A result is a dataclass (frozen, in practice) whose fields are numpy arrays, numpy scalars or plain
values (str, int, float, bool, None, and lists / dicts of them). The file holds each array or numpy scalar
as the entry ``field/{name}`` and a 0-d string entry ``meta`` with JSON: ``format``
(``"hireps-trial-result"``), ``version``, ``type`` (the dataclass's name), ``job`` (`job_identity`),
``fields`` (the plain values) and ``numpy_scalars`` (which entries are 0-d numpy scalars). Reading
rebuilds the dataclass from `dataclasses.fields`, so a field added later needs no change here; a file of
another job, another result type or with other fields raises ValueError naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from ..io import read_npz, write_npz_atomic
from .executors import stop_requested
from .methods import MethodConfig
from .results import write_json
from .runner import lock_trial

__all__ = [
    "RESULT_FORMAT",
    "RESULT_VERSION",
    "job_identity",
    "read_result",
    "remove_results",
    "result_path",
    "start_run",
    "stored_trial",
    "write_result",
]

RESULT_FORMAT = "hireps-trial-result"
RESULT_VERSION = 1


class Job(Protocol):
    """What `stored_trial` needs of a job: its method, settings (a dataclass), trial index and seed."""

    @property
    def method(self) -> MethodConfig: ...

    @property
    def settings(self) -> Any: ...

    @property
    def trial(self) -> int: ...

    @property
    def seed(self) -> np.random.SeedSequence: ...


J = TypeVar("J", bound=Job)
R = TypeVar("R")


def job_identity(job: Job) -> dict[str, Any]:
    """What a stored result must match to belong to ``job`` (JSON-normalised)."""
    m, seed = job.method, job.seed
    identity = {
        "method": m.name,
        "kind": m.kind,
        "params": repr(m.params),
        "reuse": m.reuse,
        "settings": dataclasses.asdict(job.settings),
        "trial": job.trial,
        "seed": [repr(seed.entropy), list(seed.spawn_key)],
    }
    return dict(json.loads(json.dumps(identity)))


def result_path(directory: str | os.PathLike[str], method: str, trial: int) -> Path:
    """Where trial ``trial`` of ``method`` is stored under ``directory``."""
    return Path(directory) / f"{method}-{trial}.npz"


def _plain(value: Any) -> bool:
    """Whether ``value`` survives a JSON round trip with its type (numpy scalars do not)."""
    if value is None or type(value) in (str, int, float, bool):
        return True
    if type(value) is list:
        return all(_plain(v) for v in value)
    if type(value) is dict:
        return all(type(k) is str and _plain(v) for k, v in value.items())
    return False


def write_result(path: str | os.PathLike[str], result: Any, identity: dict[str, Any]) -> None:
    """Store the dataclass ``result`` of the job ``identity`` at ``path`` atomically (see the module)."""
    if not dataclasses.is_dataclass(result) or isinstance(result, type):
        raise TypeError(f"a trial result must be a dataclass instance, not {type(result).__name__}")
    arrays: dict[str, np.ndarray[Any, Any]] = {}
    plain: dict[str, Any] = {}
    scalars: list[str] = []
    for f in dataclasses.fields(result):
        value = getattr(result, f.name)
        if isinstance(value, np.ndarray | np.generic):
            arrays[f"field/{f.name}"] = np.asarray(value)
            if isinstance(value, np.generic):
                scalars.append(f.name)
        elif _plain(value):
            plain[f.name] = value
        else:
            raise TypeError(f"{type(result).__name__}.{f.name}: cannot store a {type(value).__name__}")
    meta = {
        "format": RESULT_FORMAT,
        "version": RESULT_VERSION,
        "type": type(result).__name__,
        "job": identity,
        "fields": plain,
        "numpy_scalars": scalars,
    }
    arrays["meta"] = np.array(json.dumps(meta))
    write_npz_atomic(path, arrays)


def read_result(path: str | os.PathLike[str], result_type: type[R], identity: dict[str, Any]) -> R | None:
    """The ``result_type`` stored at ``path`` for the job ``identity``, or None if there is no file.

    ValueError (naming the file) if it is not a stored trial result, holds another type or another job's
    result, or its fields are not exactly those of ``result_type``.
    """
    path = Path(path)
    if not path.exists():
        return None
    arrays = read_npz(path)
    try:
        meta = json.loads(str(arrays.pop("meta")[()]))
        if meta.get("format") != RESULT_FORMAT:
            raise ValueError(f"format {meta.get('format')!r}")
        plain, scalars = dict(meta["fields"]), set(meta["numpy_scalars"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{path}: not a stored trial result ({exc})") from exc
    if meta.get("version") != RESULT_VERSION:
        raise ValueError(f"{path}: stored trial result of version {meta.get('version')!r}")
    if meta.get("type") != result_type.__name__:
        raise ValueError(f"{path}: holds a {meta.get('type')!r}, not a {result_type.__name__}")
    if meta.get("job") != json.loads(json.dumps(identity)):
        raise ValueError(
            f"{path}: the stored result of a different job (method, settings, trial or seed differ); "
            "start a fresh run (without --resume) or remove the file"
        )
    if not dataclasses.is_dataclass(result_type):
        raise TypeError(f"{result_type.__name__} is not a dataclass")
    stored = {k.removeprefix("field/"): v for k, v in arrays.items() if k.startswith("field/")}
    names = [f.name for f in dataclasses.fields(result_type)]
    have = set(plain) | set(stored)
    if have != set(names) or set(plain) & set(stored) or not scalars <= set(stored):
        raise ValueError(
            f"{path}: its fields do not match {result_type.__name__} "
            f"(missing: {sorted(set(names) - have)}, unknown: {sorted(have - set(names))})"
        )
    values = {n: plain[n] if n in plain else stored[n][()] if n in scalars else stored[n] for n in names}
    return result_type(**values)


def stored_trial(
    func: Callable[[J], R], job: J, *, directory: str | os.PathLike[str] | None, result_type: type[R]
) -> R:
    """``func(job)``, stored under ``directory`` (and taken from there if already stored; see the module).

    A top-level function: ``functools.partial(stored_trial, func, directory=..., result_type=...)`` is
    what process pools and `runner.run_jobs` call. Without ``directory``, just ``func(job)``.
    """
    if stop_requested():  # a worker told to stop (an interrupt): start nothing new
        raise KeyboardInterrupt
    if directory is None:
        return func(job)
    Path(directory).mkdir(parents=True, exist_ok=True)
    path = result_path(directory, job.method.name, job.trial)
    identity = job_identity(job)
    with lock_trial(path):  # held while the trial runs: a resumed run waits for an orphaned worker
        stored = read_result(path, result_type, identity)
        if stored is not None:
            return stored
        result = func(job)
        if not isinstance(result, result_type):
            raise TypeError(
                f"{func.__name__} returned a {type(result).__name__}, not a {result_type.__name__}"
            )
        write_result(path, result, identity)
    return result


def remove_results(directory: str | os.PathLike[str]) -> None:
    """Remove the stored results (and temp files) that a previous run left in ``directory``."""
    directory = Path(directory)
    if directory.is_dir():
        for path in directory.iterdir():
            if path.name.endswith((".npz", ".npz.tmp")) and path.is_file():
                path.unlink()


def start_run(out: Path, config: dict[str, Any], resume: bool) -> Path:
    """Write ``out/config.json`` now (atomically) and return the directory of stored trials, ``out/trials``.

    A fresh run (``resume`` false) first removes the results a previous run stored there, as the via-point
    commands remove their checkpoints; a resumed one keeps them.
    """
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "config.json.tmp"
    write_json(tmp, config)
    os.replace(tmp, out / "config.json")
    trials = out / "trials"
    if not resume:
        remove_results(trials)
    return trials
