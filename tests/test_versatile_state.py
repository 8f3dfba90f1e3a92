"""Files of the single-module VersatileHiREPS (main 7244ee5, tests/data/versatile_v1) still load: their
options, priors, counters and random generator become today's optimiser's, which goes on learning."""

from pathlib import Path

import numpy as np
import pytest

import hireps
from hireps import VersatileHiREPS

DATA = Path(__file__).parent / "data" / "versatile_v1"
PEAKS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]])


def reward(a):
    return -100 * np.min(np.sum((a[:, None, :] - PEAKS[None]) ** 2, axis=2), axis=1)


@pytest.mark.parametrize("stem", ["plain_pending", "contextual"])
def test_a_file_of_the_single_module_optimiser_loads_with_its_options(stem):
    opt = hireps.load(DATA / f"{stem}.npz")
    assert isinstance(opt, VersatileHiREPS)
    saved = np.load(DATA / f"{stem}_solutions.npy")  # the old optimiser's option means (at c̄), best first
    means = opt.solutions_ if opt.context_dim else opt.policy_.means_
    assert len(means) == len(saved)
    np.testing.assert_array_equal(np.sort(means, axis=0), np.sort(saved, axis=0))
    assert opt.n_evaluations_ > 0 and len(opt.history_) > 0
    assert not opt.archived_.any()


def test_a_loaded_file_of_the_single_module_optimiser_goes_on_and_holds_every_peak(tmp_path):
    opt = hireps.load(DATA / "plain_pending.npz")
    pending = hireps.io.to_arrays(opt)["state/pending/actions"]
    opt.tell(pending, reward(pending))  # its pending ask (old probes among it are accepted, not used)
    for _ in range(40):
        a = opt.ask(50)
        opt.tell(a, reward(a))
    dist = np.sqrt(((opt.solutions_[:, None] - PEAKS[None]) ** 2).sum(-1)).min(axis=0)
    assert np.all(dist < 1e-3)
    opt.save(tmp_path / "again.npz")  # and it is saved in today's format
    again = hireps.load(tmp_path / "again.npz")
    np.testing.assert_array_equal(again.solutions_, opt.solutions_)
