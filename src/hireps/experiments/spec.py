"""An experiment: one frozen dataclass whose fields, each declared once with `option`, are its command's
flags (docs/experiments.md). Its checks run when it is built (a ValueError naming the flag, before anything
touches the disk); its docstring is the command's ``--help``, ``dataclasses.asdict`` of it ``config.json``'s
``settings``. It says what differs — ``trial``, ``summarise``, ``report``, ``figure`` — and `engine` and
`results` do the rest."""

from __future__ import annotations

import dataclasses
import inspect
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .methods import REUSE, MethodConfig

Check = Callable[[Any], str | None]


def option(
    default: Any, help: str, check: Check | None = None, *, used_by: Iterable[str] = (), **kw: Any
) -> Any:
    """A field: ``check(value)`` says what is wrong with a value (None: fine); ``used_by`` the method kinds
    that use it (a value None means: each method's own default), ``param`` the constructor keyword it sets on
    them; ``parse`` its argparse type, ``method_default`` what None stands for; other keywords go to
    ``add_argument``."""
    meta = {"help": help, "check": check, "used_by": tuple(used_by), "param": kw.pop("param", None)}
    meta.update(parse=kw.pop("parse", None), method_default=kw.pop("method_default", None))
    return field(default=default, metadata={**meta, "kw": kw})


def check_fields(obj: Any) -> None:
    """Run the check of every field of the dataclass ``obj``: ValueError naming the flag."""
    for f in dataclasses.fields(obj):
        value, check = getattr(obj, f.name), f.metadata.get("check")
        if value is not None and check is not None and (why := check(value)):
            raise ValueError(f"{flag(f.name)} {why}")


def flag(name: str) -> str:
    """The command-line flag of a field: ``samples_per_iteration`` → ``--samples-per-iteration``."""
    return "--" + name.replace("_", "-")


def at_least(low: float) -> Check:
    return lambda v: None if v >= low else f"must be >= {low}, got {v}"


def positive(v: float) -> str | None:
    return None if math.isfinite(v) and v > 0 else f"must be a positive number, got {v}"


def non_negative(v: float) -> str | None:
    return None if math.isfinite(v) and v >= 0 else f"must be >= 0, got {v}"


def distinct(least: float) -> Check:
    """The check of a list of numbers (None allowed): none twice, each >= ``least``."""

    def check(values: tuple[Any, ...]) -> str | None:
        if twice := [v for v in values if values.count(v) > 1]:
            return f"gives {twice[0]} twice"
        small = [v for v in values if v is not None and v < least]
        return f"must be >= {least}, got {small[0]}" if small else None

    return check


def methods_among(known: Iterable[str], empty: bool = False) -> Check:
    """The check of a ``--methods`` list: each known, none empty or twice, at least one (unless ``empty``)."""
    known = list(known)

    def check(names: tuple[str, ...]) -> str | None:
        unknown, twice = [n for n in names if n not in known], [n for n in names if names.count(n) > 1]
        if not names and not empty:
            return f"gives no method; choose among {', '.join(known)}"
        if "" in names:
            return "holds an empty method name"
        if unknown:
            return f"names an unknown method {unknown[0]!r}; known: {', '.join(known)}"
        return f"gives method {twice[0]!r} twice" if twice else None

    return check


def one_of(known: Iterable[str]) -> Check:
    """The check of a field naming one method."""
    check = methods_among(known)
    return lambda name: check((name,))


def names(text: str) -> tuple[str, ...]:
    """A comma-separated list, as ``--methods`` takes it."""
    return tuple(n.strip() for n in text.split(",")) if text.strip() else ()


def methods_option(default: tuple[str, ...], catalogue: Mapping[str, MethodConfig]) -> Any:
    """The ``--methods`` field: a comma-separated list of names of ``catalogue`` (its help lists them)."""
    among = "; ".join(m.name + f" ({m.description})" * bool(m.description) for m in catalogue.values())
    return option(default, f"comma-separated, among: {among}.", methods_among(catalogue), parse=names)


def keep_option(default: int, what: str = "samples") -> Any:
    """The ``--keep-samples`` field of HiREPS and REPS (None: ``default``)."""
    text = f"latest {what} reused with importance weights (default: {default}; 0: none)"
    return option(None, text, non_negative, used_by=REUSE, method_default=default)


def defaults(**values: Any) -> Callable[[type], type]:
    """A class decorator (under ``@dataclass``) giving inherited fields other defaults, their help and
    checks kept: a command that is a variant of another (``reproduce fig8`` of ``tetherball``)."""

    def apply(cls: type) -> type:
        bases = [b for b in cls.__mro__[1:] if dataclasses.is_dataclass(b)]
        inherited = {f.name: f for base in bases for f in dataclasses.fields(base)}
        annotations = dict(inspect.get_annotations(cls))
        for name, value in values.items():
            setattr(cls, name, field(default=value, metadata=inherited[name].metadata))
            annotations[name] = inherited[name].type
        cls.__annotations__ = annotations
        return cls

    return apply


@dataclass(frozen=True)
class Experiment:
    """Base of every experiment (see the module docstring); its subclasses are frozen dataclasses."""

    command: ClassVar[str]  # "viapoint", "reproduce fig2", ...
    runtime: ClassVar[str]  # measured on the project's 2-core machine, shown in --help and the README
    columns: ClassVar[Mapping[str, str]]  # per-iteration records: name → "int" or "float"
    catalogue: ClassVar[Mapping[str, MethodConfig]] = {}  # the methods --methods names
    action_dim: ClassVar[int] = 10  # of the task: every method is built once on it, as a check
    workers: ClassVar[int | None] = None  # the default --workers (None: every core)
    progress_lines: ClassVar[bool] = False  # in this process, a line per iteration instead of a progress bar
    keep_optimisers: ClassVar[bool] = False  # each trial's final optimiser in trials/{method}-{trial}.npz
    pictures: ClassVar[tuple[str, ...]] = ()  # what its figures' names start with (--overwrite removes them)

    def __post_init__(self) -> None:
        check_fields(self)
        self.check()

    def check(self) -> None:
        """Checks between fields (ValueError naming the flags)."""

    @property
    def n_trials(self) -> int:
        return int(getattr(self, "trials", 1))

    def configs(self) -> list[MethodConfig]:
        """The methods before the flags' hyper-parameters are applied (default: ``--methods``)."""
        return [self.catalogue[n] for n in getattr(self, "methods", ())]

    def plan(self) -> list[MethodConfig]:
        """The methods of the run, with the hyper-parameters the flags set; ValueError for a flag that no
        chosen method uses, or a method that does not build."""
        methods = self.configs()
        for f in dataclasses.fields(self):
            value, used_by, param = getattr(self, f.name), f.metadata.get("used_by"), f.metadata.get("param")
            if value is None or not used_by:
                continue
            if not {m.kind for m in methods} & set(used_by):
                chosen = ",".join(m.name for m in methods)
                raise ValueError(f"{flag(f.name)} is used by {' and '.join(used_by)} only; not by {chosen}")
            if param is not None:
                methods = [m.with_params(**{param: value}) if m.kind in used_by else m for m in methods]
        d = self.action_dim
        for m in methods:
            try:
                m.build(d, np.zeros(d), np.eye(d), self.batch(m), self.keep(m), np.random.default_rng(0))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"method {m.name}: {exc}") from None
        return methods

    def build(self, method: MethodConfig, task: Any, rng: np.random.Generator, iterations: int) -> Any:
        """The optimiser of ``method`` for ``task``'s initial distribution, budget ``iterations``."""
        n = self.batch(method)
        return method.build(
            task.action_dim, task.init_mean, task.init_cov, n, self.keep(method), rng, n * iterations
        )

    def batch(self, method: MethodConfig) -> int:
        """Samples per iteration of ``method`` (CMA-ES: its population)."""
        return int(getattr(self, "samples_per_iteration", 2))

    def keep(self, method: MethodConfig) -> int:
        """Samples ``method`` reuses with importance weights: ``--keep-samples`` or the command's default."""
        f = self.__dataclass_fields__.get("keep_samples")
        if f is None or not method.reuse:
            return 0
        return f.metadata["method_default"] if getattr(self, f.name) is None else getattr(self, f.name)

    def describe(self) -> str:
        """The run in one line: the head of its report and (in `title`) of its figures' titles."""
        raise NotImplementedError

    def title(self) -> str:
        return f"hireps {self.command} — {self.describe()}"

    def inputs(self) -> dict[str, Path]:
        """Directories the run reads (flag → path): refused as its --out, and checked for provenance."""
        return {}

    def provenance(self) -> dict[str, Any]:
        """What ``config.json`` records besides the settings, which no flag sets (e.g. the physics)."""
        return {}

    def trial(self, method: MethodConfig, k: int, seed: np.random.SeedSequence, threads: int | None) -> Any:
        """Trial ``k`` of ``method`` (an `engine.Trial`), from ``seed``, its simulations on ``threads``."""
        raise NotImplementedError

    def summarise(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        """``summary.json`` from the run's files; `report` the tables (`results.Table`) and lines that
        `hireps show` prints under `describe`; `figure` the figures by name (a callable: a picture of its
        own kind, e.g. a GIF, that writes itself)."""
        raise NotImplementedError

    def report(self, summary: dict[str, Any]) -> list[Any]:
        raise NotImplementedError

    def figure(self, records: Any, trials: list[dict[str, Any]]) -> dict[str, Any]:
        return {}


@dataclass(frozen=True)
class Trials(Experiment):
    """An experiment of independent seeded trials (every one but tetherball-degeneration)."""

    seed: int = option(
        0, "root seed: trial k of every method draws from SeedSequence(seed).spawn(trials)[k]", at_least(0)
    )
    trials: int = option(10, "independent trials per method", at_least(1))


@dataclass(frozen=True)
class Budget(Trials):
    """Trials of ``iterations`` = ⌊total / N⌋ updates of N new samples each."""

    samples_per_iteration: int = option(30, "new samples N per iteration (CMA-ES: population)", at_least(2))
    total_samples: int = option(6200, "budget of new samples: ⌊total / N⌋ iterations", at_least(1))

    def check(self) -> None:
        if self.total_samples < self.samples_per_iteration:
            raise ValueError("--total-samples must be at least --samples-per-iteration")

    @property
    def iterations(self) -> int:
        return self.total_samples // self.samples_per_iteration


def by_method(trials: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The trials of each method, in the order of the methods and trials."""
    out: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        out.setdefault(t["method"], []).append(t)
    return out
