"""Regenerate tetherball_fixtures.json: one left- and one right-winding action of the tetherball task.

They are the fastest-winding action of each direction among 2,000 draws (seed 0) from the task's initial
search distribution N(init_mean, init_cov) — found by search, not by learning — of those that wind the same
way at the converged reference step (`Tetherball.reference`). Run from the repository root:

    python tests/data/make_tetherball_fixtures.py
"""

import json
from pathlib import Path

import numpy as np

from hireps.tasks.tetherball import Tetherball

task = Tetherball()
draws = np.random.default_rng(0).multivariate_normal(task.init_mean, task.init_cov, size=2000)
ep = task.simulate(draws)
winding = np.flatnonzero(ep.wound)
reference = task.reference().simulate(draws[winding])
same = np.zeros(len(draws), dtype=bool)
same[winding] = reference.direction == ep.direction[winding]
fixtures = {"how": __doc__.strip().splitlines()[0] + " See make_tetherball_fixtures.py."}
for name, sign in (("left", 1), ("right", -1)):
    candidates = np.flatnonzero((ep.direction == sign) & same)
    best = candidates[np.argmax(ep.speed[candidates])]
    fixtures[name] = {"action": draws[best].tolist(), "speed": float(ep.speed[best]), "index": int(best)}
    print(name, len(candidates), "winding draws (also at the reference); best speed", ep.speed[best])
Path(__file__).with_name("tetherball_fixtures.json").write_text(json.dumps(fixtures, indent=1))
