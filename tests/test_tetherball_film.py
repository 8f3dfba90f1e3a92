"""The robot's pictures: a filmstrip PNG and a GIF of learned-like episodes, rendered offscreen.

Rendering runs in a subprocess so that MuJoCo picks its GL backend fresh (EGL without a display); where no
backend exists on the machine the tests are skipped with the renderer's reason.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FIXTURES = Path(__file__).parent / "data" / "tetherball_fixtures.json"

SCRIPT = """
import json, sys
from pathlib import Path
import numpy as np
from hireps.tasks.tetherball import Tetherball
from hireps.tasks.tetherball.drawings import filmstrip, write_animation
from hireps.tasks.tetherball.render import renderer_or_reason
from matplotlib.backends.backend_agg import FigureCanvasAgg

out = Path(sys.argv[1])
task = Tetherball(threads=1)
renderer, why = renderer_or_reason(task, 24, 32)
if renderer is None:
    print("NO-GL " + why)
    raise SystemExit(0)
renderer.close()
fixtures = json.loads(Path(sys.argv[2]).read_text())
chosen = {f"best {k}": np.array(fixtures[k]["action"]) for k in ("left", "right")}
fig = filmstrip(task, chosen, frames=4)
FigureCanvasAgg(fig)
fig.savefig(out / "filmstrip.png", dpi="figure")
assert write_animation(task, chosen["best right"], out / "right.gif", fps=4) == ""
print("OK")
"""


@pytest.fixture(scope="module")
def pictures(tmp_path_factory):
    out = tmp_path_factory.mktemp("film")
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(out), str(FIXTURES)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    if done.stdout.startswith("NO-GL"):
        pytest.skip(done.stdout.strip())
    assert done.stdout.strip().endswith("OK")
    return out


def test_filmstrip_is_a_non_blank_image_of_the_expected_size(pictures):
    from PIL import Image

    with Image.open(pictures / "filmstrip.png") as image:
        pixels = np.asarray(image.convert("RGB"), dtype=float)
    # 2 rows x 4 frames of 2.2 x 1.9 inches (+ title) at 90 dpi
    assert pixels.shape == (round((1.9 * 2 + 0.4) * 90), round(2.2 * 4 * 90), 3)
    assert pixels.std() > 20  # not one colour: scenes and labels were drawn


def test_animation_has_one_rendered_frame_per_quarter_second(pictures):
    from PIL import Image

    with Image.open(pictures / "right.gif") as gif:
        assert gif.size == (320, 240)
        frames = []
        for k in range(gif.n_frames):
            gif.seek(k)
            frames.append(np.asarray(gif.convert("RGB"), dtype=float))
    assert len(frames) >= 3
    assert all(f.std() > 5 for f in frames)  # rendered scenes, not blank frames
    # something moved: some frame differs from the first (the last may be close to it, the arm back at rest)
    assert max(np.abs(f - frames[0]).mean() for f in frames[1:]) > 0.5


def test_fixture_actions_are_the_winding_ones():
    from hireps.tasks.tetherball import Tetherball

    fixtures = json.loads(FIXTURES.read_text())
    ep = Tetherball(threads=1).simulate(np.array([fixtures[k]["action"] for k in ("left", "right")]))
    assert list(ep.direction) == [1, -1]
