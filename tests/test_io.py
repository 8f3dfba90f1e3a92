"""Save and load without pickle: exact continuation, and clear errors for files we did not write."""

import io
import json
import os
import warnings
import zipfile
from dataclasses import astuple

import numpy as np
import pytest

import hireps
from hireps import REPS, HiREPS


def reward(actions, contexts=None):
    shift = 0.0 if contexts is None else contexts[:, :1]
    return -np.sum((actions - 1.0 - shift) ** 2, axis=1)


def step(opt, n=25, rng=None):
    s = None if opt.context_dim == 0 else rng.uniform(-1, 1, size=(n, opt.context_dim))
    a = opt.ask(n, contexts=s)
    opt.tell(a, reward(a, s), contexts=s)


def same_state(a, b):
    np.testing.assert_array_equal(a.policy_.options.offsets, b.policy_.options.offsets)
    np.testing.assert_array_equal(a.policy_.options.covs, b.policy_.options.covs)
    np.testing.assert_array_equal(a.policy_.priors_, b.policy_.priors_)
    assert len(a.history_) == len(b.history_)
    for x, y in zip(a.history_, b.history_, strict=True):
        np.testing.assert_array_equal(np.array(astuple(x), float), np.array(astuple(y), float))


@pytest.mark.parametrize(
    "make",
    [
        lambda: HiREPS(3, n_options=5, keep_samples=60, init_cov=2.0, rng=1),
        lambda: HiREPS(2, context_dim=1, n_options=3, kappa=None, keep_samples=None, rng=2),
        lambda: REPS(3, keep_samples=50, cov_shrinkage=4.0, rng=np.random.default_rng(3)),
        lambda: HiREPS(3, n_options=3, keep_samples=40, max_entropy_loss=0.05, rng=4),
    ],
)
def test_a_loaded_optimiser_continues_exactly(make, tmp_path):
    warnings.simplefilter("ignore")
    original = make()
    rng_a = np.random.default_rng(0)
    for _ in range(4):
        step(original, rng=rng_a)
    original.save(tmp_path / "opt.npz")
    loaded = hireps.load(tmp_path / "opt.npz")
    assert type(loaded) is type(original)
    rng_a, rng_b = np.random.default_rng(9), np.random.default_rng(9)  # the same contexts for both
    for _ in range(4):
        step(original, rng=rng_a)
        step(loaded, rng=rng_b)
    same_state(original, loaded)


def test_a_file_written_before_max_entropy_loss_existed_loads_without_the_bound(tmp_path):
    opt = HiREPS(2, n_options=3, keep_samples=30, rng=5)
    step(opt)
    opt.save(tmp_path / "new.npz")
    with np.load(tmp_path / "new.npz", allow_pickle=False) as f:
        arrays = dict(f)
    meta = json.loads(str(arrays["meta"][()]))
    del meta["params"]["max_entropy_loss"]  # what version-1 files written before it look like
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    loaded = hireps.load(tmp_path / "old.npz")
    assert loaded.max_entropy_loss is None
    step(opt)
    step(loaded)
    same_state(opt, loaded)


def test_a_pending_ask_survives_the_round_trip(tmp_path):
    opt = HiREPS(2, n_options=3, keep_samples=40, rng=5)
    step(opt)
    asked = opt.ask(20)
    opt.save(tmp_path / "opt.npz")
    loaded = hireps.load(tmp_path / "opt.npz")
    opt.tell(asked, reward(asked))
    loaded.tell(asked, reward(asked))
    same_state(opt, loaded)
    np.testing.assert_array_equal(opt.last_options_, loaded.last_options_)


def test_policy_round_trip(tmp_path):
    opt = HiREPS(2, context_dim=2, n_options=3, rng=0)
    step(opt, rng=np.random.default_rng(1))
    hireps.save(opt.policy_, tmp_path / "policy.npz")
    policy = hireps.load(tmp_path / "policy.npz")
    s = np.random.default_rng(2).normal(size=(5, 2))
    a = np.random.default_rng(3).normal(size=(5, 2))
    np.testing.assert_array_equal(policy.log_prob(a, s), opt.policy_.log_prob(a, s))


def test_files_hold_no_pickled_objects(tmp_path):
    opt = HiREPS(2, n_options=3, keep_samples=30, rng=0)
    step(opt)
    opt.save(tmp_path / "opt.npz")
    with np.load(tmp_path / "opt.npz", allow_pickle=False) as data:
        assert all(data[key].dtype != object for key in data.files)
    assert not (tmp_path / "opt.npz.tmp").exists()


def write_npz(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


class Boom:
    """Loading a pickle of this would create a file: proof that code ran."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_bad_files_raise_a_clear_error_and_execute_nothing(tmp_path):
    good = tmp_path / "good.npz"
    opt = HiREPS(2, n_options=3, rng=0)
    step(opt)
    opt.save(good)
    raw = good.read_bytes()

    cases = {}
    cases["truncated"] = raw[: len(raw) // 2]
    cases["garbage"] = os.urandom(300)
    cases["empty"] = b""
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        with pytest.raises(ValueError, match="hireps"):
            hireps.load(tmp_path / name)

    marker = tmp_path / "code_ran"
    write_npz(tmp_path / "hostile.npz", meta=np.array([Boom(str(marker))], dtype=object))
    with pytest.raises(ValueError):
        hireps.load(tmp_path / "hostile.npz")
    assert not marker.exists()

    with zipfile.ZipFile(good) as zf:
        meta = json.loads(str(np.load(io.BytesIO(zf.read("meta.npy")))[()]))
    for name, change, message in [
        ("v", {"version": 999}, "format version 999"),
        ("f", {"format": "other"}, "not a hireps file"),
        ("k", {"kind": "os.system"}, "unknown kind"),
        ("p", {"params": {"epsilon": 1.0}}, "parameters"),
    ]:
        with np.load(good) as data:
            arrays = {k: data[k] for k in data.files}
        arrays["meta"] = np.array(json.dumps({**meta, **change}))
        write_npz(tmp_path / f"{name}.npz", **arrays)
        with pytest.raises(ValueError, match=message):
            hireps.load(tmp_path / f"{name}.npz")

    with np.load(good) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["policy/options/covs"] = -arrays["policy/options/covs"]
    write_npz(tmp_path / "not_pd.npz", **arrays)
    with pytest.raises(ValueError, match="positive definite"):
        hireps.load(tmp_path / "not_pd.npz")
