"""The classes own their state: get_params / to_state / from_state, old files, no foreign private attributes,
no import cycle."""

from __future__ import annotations

import inspect
import json
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import hireps
import hireps.io
from hireps import REPS, GaussianGating, HierarchicalPolicy, HiREPS, LinearGaussian, VersatileHiREPS
from hireps.sampling import SampleBuffer, SamplingDistribution

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_io_fixtures as fixtures  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::hireps.ConstraintWarning")


def reward(actions, contexts=None):
    return fixtures.reward(actions, contexts)


def step(opt, rng, n=12):
    s = rng.uniform(-1, 1, size=(n, opt.context_dim)) if opt.context_dim else None
    a = opt.ask(n, contexts=s)
    opt.tell(a, reward(a, s), contexts=s)


def assert_same_state(a, b, rtol=0.0):
    """Equal ``to_state()``: the same JSON metadata and the same arrays (keys, order, dtypes, bits).

    With ``rtol`` > 0 the floats (in the metadata and the arrays) need only agree to that relative tolerance;
    everything else stays exact. For an object saved on another machine against one computed here: numpy's
    and BLAS's kernels depend on the CPU (its vector instructions), so the last bits of a result do."""
    meta_a, arrays_a = a.to_state()
    meta_b, arrays_b = b.to_state()
    if rtol:
        _assert_close_json(meta_a, meta_b, rtol)
    else:
        assert json.dumps(meta_a) == json.dumps(meta_b)
    assert list(arrays_a) == list(arrays_b)
    for key in arrays_a:
        x, y = np.asarray(arrays_a[key]), np.asarray(arrays_b[key])
        assert x.dtype == y.dtype and x.shape == y.shape, key
        if rtol and x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol, err_msg=key)
        else:
            np.testing.assert_array_equal(x, y, err_msg=key)


def _assert_close_json(a, b, rtol):
    assert type(a) is type(b), (a, b)
    if isinstance(a, dict):
        assert list(a) == list(b)
        for key in a:
            _assert_close_json(a[key], b[key], rtol)
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_close_json(x, y, rtol)
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=rtol, abs=rtol)
    else:
        assert a == b


CROSS_MACHINE = 1e-9
"""Relative tolerance between a fixture written on another machine and the same object computed here."""


def as_if_from_a_file(state):
    """The state as a file gives it back: JSON-normalised metadata, copied arrays."""
    meta, arrays = state
    return json.loads(json.dumps(meta)), {k: np.array(v) for k, v in arrays.items()}


OPTIMISERS = {
    "hireps, reuse": lambda: HiREPS(3, n_options=5, keep_samples=40, init_cov=2.0, rng=1),
    "hireps, contexts": lambda: HiREPS(
        2, context_dim=2, n_options=3, kappa=None, features="quadratic", max_entropy_loss=0.1, rng=2
    ),
    "hireps, contexts and reuse": lambda: HiREPS(2, context_dim=1, n_options=4, keep_samples=30, rng=3),
    "reps": lambda: REPS(3, keep_samples=30, cov_shrinkage=2.0, rng=np.random.default_rng(4)),
    "reps, contexts": lambda: REPS(2, context_dim=2, rng=5),
}


@pytest.mark.parametrize("name", list(OPTIMISERS))
@pytest.mark.parametrize("when", ["fresh", "after updates", "pending ask"])
def test_from_state_of_to_state_is_the_same_optimiser_and_continues_bit_for_bit(name, when):
    original = OPTIMISERS[name]()
    rng = np.random.default_rng(0)
    if when != "fresh":
        for _ in range(3):
            step(original, rng)
    pending = None
    if when == "pending ask":
        s = rng.uniform(-1, 1, size=(10, original.context_dim)) if original.context_dim else None
        pending = (original.ask(10, contexts=s), s)
    shared = type(original).from_state(*original.to_state())  # in memory: arrays shared
    copied = type(original).from_state(*as_if_from_a_file(original.to_state()))
    for restored in (shared, copied):
        assert type(restored) is type(original)
        assert_same_state(original, restored)
    for opt in (original, shared, copied):
        if pending is not None:
            a, s = pending
            opt.tell(a[::-1], reward(a, s)[::-1], contexts=None if s is None else s[::-1])
        rng_k = np.random.default_rng(9)  # the same contexts for every copy
        for _ in range(3):
            step(opt, rng_k)
    assert_same_state(original, shared)
    assert_same_state(original, copied)
    assert len(original.history_) == (0 if when == "fresh" else 3) + 3 + (pending is not None)


def test_from_state_of_the_other_class_is_refused():
    opt = HiREPS(2, n_options=3, rng=0)
    with pytest.raises(ValueError, match="do not match REPS"):
        REPS.from_state(*opt.to_state())
    with pytest.raises(ValueError, match="do not match HiREPS"):
        HiREPS.from_state(*REPS(2, rng=0).to_state())


def test_sample_buffer_round_trip_and_continuation():
    opt = HiREPS(2, context_dim=1, n_options=3, keep_samples=25, rng=0)
    rng = np.random.default_rng(1)
    for _ in range(4):
        step(opt, rng, n=10)  # 25 kept of 40: three sampling distributions
    buf = opt.buffer_
    assert len(buf.distributions) == 3
    meta, arrays = as_if_from_a_file(buf.to_state())
    assert meta["capacity"] == 25 and [d["id"] for d in meta["distributions"]] == list(buf.distributions)
    restored = SampleBuffer.from_state(meta, arrays)
    assert_same_state(buf, restored)
    np.testing.assert_array_equal(restored.log_importance_weights(), buf.log_importance_weights())
    assert restored.newest == buf.newest
    for h, q in buf.distributions.items():
        assert restored.distributions[h].floor == q.floor
    # One more batch into each: the cached densities and the truncation agree bit for bit.
    s = rng.uniform(-1, 1, size=(10, 1))
    a, _ = opt.policy_.sample(s, np.random.default_rng(2), floor=0.3)
    q, batch_id = SamplingDistribution(opt.policy_, 0.3), buf.newest + 1
    for b in (buf, restored):
        b.add(a, s, reward(a, s), batch_id, q)
    assert_same_state(buf, restored)
    np.testing.assert_array_equal(restored.log_importance_weights(), buf.log_importance_weights())

    empty = SampleBuffer(None)
    assert_same_state(empty, SampleBuffer.from_state(*as_if_from_a_file(empty.to_state())))


def test_sample_buffer_from_state_rejects_inconsistent_states():
    opt = HiREPS(2, n_options=3, keep_samples=30, rng=0)
    step(opt, np.random.default_rng(0))
    meta, arrays = as_if_from_a_file(opt.buffer_.to_state())
    with pytest.raises(ValueError, match="does not match its distributions"):
        SampleBuffer.from_state({**meta, "distributions": []}, arrays)
    with pytest.raises(ValueError, match="inconsistent shapes"):
        SampleBuffer.from_state(meta, {**arrays, "rewards": arrays["rewards"][:-1]})
    with pytest.raises(ValueError, match="NaN or inf"):
        SampleBuffer.from_state(meta, {**arrays, "actions": arrays["actions"] * np.nan})
    with pytest.raises(ValueError, match="capacity"):
        SampleBuffer.from_state({**meta, "capacity": -1}, arrays)


def test_hierarchical_policy_round_trip_and_checks():
    opt = HiREPS(3, context_dim=2, n_options=4, rng=0)
    step(opt, np.random.default_rng(1), n=20)
    policy = opt.policy_
    meta, arrays = as_if_from_a_file(policy.to_state())
    assert meta == {} and all(v.dtype == np.float64 for v in arrays.values())
    restored = HierarchicalPolicy.from_state(meta, arrays)
    assert_same_state(policy, restored)
    s = np.random.default_rng(2).normal(size=(6, 2))
    a = np.random.default_rng(3).normal(size=(6, 3))
    np.testing.assert_array_equal(restored.log_prob(a, s), policy.log_prob(a, s))
    np.testing.assert_array_equal(
        restored.sample(s, np.random.default_rng(4))[0], policy.sample(s, np.random.default_rng(4))[0]
    )
    for key, value, message in [
        ("gating/priors", arrays["gating/priors"][:-1], "priors has shape"),
        ("gating/priors", np.full(4, 0.5), "sum to one"),
        ("options/offsets", arrays["options/offsets"].astype(np.float32), "float64"),
        ("options/covs", -arrays["options/covs"], "positive definite"),
        ("gating/context_covs", arrays["gating/context_covs"][:, :1], "context_covs has shape"),
    ]:
        with pytest.raises(ValueError, match=message):
            HierarchicalPolicy.from_state({}, {**arrays, key: value})


# ------------------------------------------------------------------------------------------------
# get_params
# ------------------------------------------------------------------------------------------------

HIREPS_ARGS = dict(
    action_dim=3,
    context_dim=1,
    n_options=5,
    epsilon=0.5,
    kappa=0.8,
    init_mean=[1.0, 2.0, 3.0],
    init_cov=[[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, 3.0]],
    keep_samples=40,
    min_options=2,
    min_samples_per_option=3,
    prior_threshold=1e-3,
    features="quadratic",
    ridge=1e-5,
    cov_shrinkage=1.0,
    max_entropy_loss=0.2,
    kl_tolerance=0.2,
)
REPS_ARGS = {k: v for k, v in HIREPS_ARGS.items() if k in inspect.signature(REPS).parameters}


@pytest.mark.parametrize(("cls", "args"), [(HiREPS, HIREPS_ARGS), (REPS, REPS_ARGS)])
def test_get_params_are_the_constructor_arguments_and_rebuild_the_optimiser(cls, args):
    opt = cls(**args, rng=3)
    params = opt.get_params()
    assert list(params) == [p for p in inspect.signature(cls).parameters if p != "rng"]
    assert params == args
    assert json.loads(json.dumps(params)) == params  # JSON-able
    rebuilt = type(opt)(**opt.get_params(), rng=3)
    assert rebuilt.get_params() == params
    assert_same_state(opt, rebuilt)  # the same configuration and seed: the same optimiser
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    step(opt, rng_a)
    step(rebuilt, rng_b)
    assert_same_state(opt, rebuilt)


def test_get_params_of_defaults_normalised_arguments_and_a_fitted_optimiser():
    opt = HiREPS(2, init_cov=4.0, keep_samples=0, rng=0)
    params = opt.get_params()
    assert params["init_cov"] == [[4.0, 0.0], [0.0, 4.0]] and params["init_mean"] == [0.0, 0.0]
    assert params["keep_samples"] is None  # 0 and None both mean "no reuse"
    step(opt, np.random.default_rng(0))
    assert opt.get_params() == params  # fitting changes state, never parameters
    assert REPS(2, rng=0).get_params()["max_entropy_loss"] is None


# ------------------------------------------------------------------------------------------------
# Files written before the classes owned their state (tests/data/io_v1, see make_io_fixtures.py)
# ------------------------------------------------------------------------------------------------


def _stored(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


FIXTURES = ["hireps_reuse_pending", "hireps_contexts", "reps", "hireps_fresh", "policy"]


@pytest.mark.parametrize("stem", FIXTURES)
def test_files_of_the_previous_code_load_identically_and_are_written_back_key_for_key(stem):
    warnings.simplefilter("ignore")
    path = DATA / "io_v1" / f"{stem}.npz"
    loaded = hireps.load(path)
    built = fixtures.optimisers()
    expected = built["hireps_contexts"].policy_ if stem == "policy" else built[stem]
    assert type(loaded) is type(expected)
    # The object the old code saved, as this machine computes it (to its last bits where the CPU is the same).
    assert_same_state(loaded, expected, rtol=CROSS_MACHINE)
    stored, written = _stored(path), hireps.io.to_arrays(loaded)
    assert list(written) == list(stored)  # the same keys in the same order, the same JSON
    for key in stored:
        assert written[key].dtype == stored[key].dtype, key
        np.testing.assert_array_equal(written[key], stored[key], err_msg=key)
    if stem == "policy":
        return
    if stem == "hireps_reuse_pending":  # the pending ask of the file is told (each object's own: they can
        for opt in (loaded, expected):  # differ in the last bits where the file was written on another CPU)
            a = hireps.io.to_arrays(opt)["pending/actions"]
            opt.tell(a, reward(a))
    for opt in (loaded, expected):
        rng = np.random.default_rng(3)
        for _ in range(2):
            step(opt, rng)
    assert_same_state(loaded, expected, rtol=CROSS_MACHINE)


def test_a_runner_checkpoint_of_the_previous_code_keeps_its_optimiser_and_is_refused_clearly(tmp_path):
    """The checkpoint format of the one trial engine replaced the runner's: an old checkpoint's optimiser
    still loads bit for bit, and the engine refuses the old file with a clear error (nothing resumes it
    wrongly)."""
    from hireps.experiments import run_trial

    stored = _stored(DATA / "io_v1" / "checkpoints" / "hireps-0.npz")
    opt = hireps.io.from_arrays({k[4:]: v for k, v in stored.items() if k.startswith("opt/")})
    written = hireps.io.to_arrays(opt)
    assert list(written) == [k[4:] for k in stored if k.startswith("opt/")]
    for key, value in written.items():
        np.testing.assert_array_equal(value, stored[f"opt/{key}"], err_msg=key)
    job = fixtures.checkpoint_job()
    shutil.copy(DATA / "io_v1" / "checkpoints" / "hireps-0.npz", tmp_path / "hireps-0.ckpt.npz")
    with pytest.raises(ValueError, match=r"hireps-0\.ckpt\.npz: not a hireps checkpoint"):
        run_trial(job, tmp_path)


# ------------------------------------------------------------------------------------------------
# Nobody touches another module's private attributes
# ------------------------------------------------------------------------------------------------

SPIED = (HiREPS, VersatileHiREPS, SampleBuffer, HierarchicalPolicy, GaussianGating, LinearGaussian)
MUTABLE = (HiREPS, VersatileHiREPS, SampleBuffer)


@pytest.fixture
def foreign_private_access(monkeypatch):
    """Records (class, attribute, module, read/write) of every access to a private (``_x``) attribute of an
    instance of the spied classes from code outside the modules that define the instance's class."""
    seen: list[tuple[str, str, str, str]] = []

    def foreign(obj, name):
        if not name.startswith("_") or name.startswith("__"):
            return None
        caller = sys._getframe(2).f_globals.get("__name__", "?")
        owners = {k.__module__ for k in type(obj).__mro__}
        return None if caller in owners else caller

    for cls in SPIED:
        get = cls.__getattribute__

        def getattribute(self, name, _get=get):
            caller = foreign(self, name)
            if caller is not None:
                seen.append((type(self).__name__, name, caller, "read"))
            return _get(self, name)

        monkeypatch.setattr(cls, "__getattribute__", getattribute)
    for cls in MUTABLE:
        put = cls.__setattr__

        def setattr_(self, name, value, _put=put):
            caller = foreign(self, name)
            if caller is not None:
                seen.append((type(self).__name__, name, caller, "write"))
            _put(self, name, value)

        monkeypatch.setattr(cls, "__setattr__", setattr_)
    return seen


def test_the_spy_sees_a_foreign_private_access(foreign_private_access):
    opt = HiREPS(2, n_options=2, rng=0)
    exec("opt._asks; opt._asks = 3", {"__name__": "hireps.io", "opt": opt})  # as if io did it
    assert ("HiREPS", "_asks", "hireps.io", "read") in foreign_private_access
    assert ("HiREPS", "_asks", "hireps.io", "write") in foreign_private_access


def test_saving_and_loading_touch_no_private_attribute_of_another_module(foreign_private_access, tmp_path):
    rng = np.random.default_rng(0)
    objects = []
    for make in OPTIMISERS.values():
        opt = make()
        for _ in range(2):
            step(opt, rng)
        opt.ask(10, contexts=rng.uniform(-1, 1, size=(10, opt.context_dim)) if opt.context_dim else None)
        objects += [opt, opt.policy_]
    versatile = VersatileHiREPS(2, n_options=2, rng=0)
    a = versatile.ask(12)
    versatile.tell(a, reward(a))
    objects.append(versatile)
    foreign_private_access.clear()
    for i, obj in enumerate(objects):
        hireps.save(obj, tmp_path / f"{i}.npz")
        loaded = hireps.load(tmp_path / f"{i}.npz")
        hireps.io.from_arrays(hireps.io.to_arrays(loaded))
        if isinstance(obj, HiREPS):
            obj.save(tmp_path / f"{i}-method.npz")
            type(obj).from_state(*obj.to_state())
    assert foreign_private_access == []


# ------------------------------------------------------------------------------------------------
# No import cycle
# ------------------------------------------------------------------------------------------------


def _python(code, cwd):
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, cwd=cwd, timeout=120
    )


@pytest.mark.parametrize("first", ["hireps.hireps", "hireps.io", "hireps.reps", "hireps.sampling"])
def test_each_module_imports_first_in_a_fresh_interpreter(first, tmp_path):
    result = _python(f"import {first}\nimport hireps.io, hireps.hireps\nprint(hireps.io.load)", tmp_path)
    assert result.returncode == 0, result.stderr


def test_the_optimisers_save_without_hireps_io(tmp_path):
    """With the package's ``__init__`` skipped and ``hireps.io`` made unimportable, the core modules import,
    run and save: they do not import io, at module level or later."""
    package = Path(hireps.__file__).parent
    code = f"""
        import sys, types, warnings
        import numpy as np
        warnings.simplefilter("ignore")
        bare = types.ModuleType("hireps")
        bare.__path__ = [{str(package)!r}]
        sys.modules["hireps"] = bare
        sys.modules["hireps.io"] = None  # any import of hireps.io raises ImportError
        from hireps.hireps import HiREPS
        from hireps.reps import REPS
        for name, opt in [("h", HiREPS(2, n_options=3, keep_samples=20, rng=0)), ("r", REPS(2, rng=1))]:
            a = opt.ask(10)
            opt.tell(a, -np.sum(a**2, axis=1))
            opt.ask(10)
            opt.save(f"{{name}}.npz")
        assert "hireps.versatile" not in sys.modules and sys.modules["hireps.io"] is None
    """
    result = _python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    expected = {"h": HiREPS(2, n_options=3, keep_samples=20, rng=0), "r": REPS(2, rng=1)}
    for name, opt in expected.items():
        a = opt.ask(10)
        opt.tell(a, -np.sum(a**2, axis=1))
        opt.ask(10)
        assert_same_state(hireps.load(tmp_path / f"{name}.npz"), opt)
