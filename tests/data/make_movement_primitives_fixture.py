"""Regenerate movement_primitives_dmp.json: DMP rollouts of the movement_primitives package (reference data).

``tests/test_dmp.py`` checks `hireps.dmp.DMP` against these rollouts on every run, without the package:
movement_primitives 0.9.1 ships only a source distribution (a Cython extension built with a C compiler,
about 45 s here) and does not declare the pytransform3d it imports (only in its ``all`` extra, with open3d
and pybullet), so it is not a test dependency. To regenerate (deterministic; run from the repository root):

    pip install movement_primitives==0.9.1 pytransform3d==3.18.0
    python tests/data/make_movement_primitives_fixture.py
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import numpy as np
from movement_primitives.dmp import DMP

OUT = Path(__file__).with_name("movement_primitives_dmp.json")

# Zero forcing weights: the transformation system alone (our classic DMP and theirs differ in the basis).
CASES = [
    {"start": [0.0], "goal": [1.0]},
    {"start": [0.3, -0.2], "goal": [-1.0, 2.0]},
]
SETTINGS = {"execution_time": 1.0, "dt": 0.01, "n_weights_per_dim": 10, "int_dt": 1e-4}


def main() -> None:
    cases = []
    for case in CASES:
        dmp = DMP(n_dims=len(case["start"]), **SETTINGS)
        dmp.configure(start_y=np.array(case["start"]), goal_y=np.array(case["goal"]))
        times, positions = dmp.open_loop()
        cases.append({**case, "times": times.tolist(), "positions": positions.tolist()})
    content = {
        "source": f"movement_primitives {importlib.metadata.version('movement_primitives')}, "
        "DMP(...).open_loop() with zero weights",
        "settings": SETTINGS,
        "cases": cases,
    }
    OUT.write_text(json.dumps(content, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
