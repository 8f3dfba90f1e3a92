"""The contextual via-point task against independent truth, and the contextual experiment."""

import json

import numpy as np
import pytest
from scipy.optimize import minimize

from hireps import HiREPS
from hireps.cli import main
from hireps.experiments.contextual import greedy_actions
from hireps.tasks import MODES
from hireps.tasks.contextual_viapoint import ContextualViaPoint

SCALE = 1e3


@pytest.fixture(scope="module")
def task():
    return ContextualViaPoint()


def slack_optimum(task, label, s):
    """The mode's best reward in context s by SLSQP on the L1 problem with slack variables (no KKT system):
    max −df Σ t_k − af ‖A w‖² s.t. |x_k − v_k| ≤ t_k, the mode's sides at 0.25 s and 0.75 s."""
    base = task.base
    c, a = base._positions_basis[:, base.via_steps].T, base._accelerations_basis.T
    v = np.array([0.5 + task.shift * s if label[0] == "+" else -0.5, 0.0, 0.2 if label[1] == "+" else -0.2])
    sign = np.array([1.0 if x == "+" else -1.0 for x in label])
    d, df, af = c.shape[1], task.distance_factor, task.acceleration_factor

    def cost(z):
        return (df * z[d:].sum() + af * np.sum((a @ (SCALE * z[:d])) ** 2)) / 100.0

    def jac(z):
        return np.concatenate([2 * af * SCALE * a.T @ (a @ (SCALE * z[:d])), np.full(3, df)]) / 100.0

    cons = [
        {"type": "ineq", "fun": lambda z: z[d:] - (SCALE * c @ z[:d] - v)},
        {"type": "ineq", "fun": lambda z: z[d:] + (SCALE * c @ z[:d] - v)},
        {"type": "ineq", "fun": lambda z: sign * (SCALE * c[[0, 2]] @ z[:d])},
    ]
    z, best = np.concatenate([np.zeros(d), np.abs(v) + 1.0]), np.inf
    # SLSQP can stop short of the optimum at its precision limit, where it stops depending on the BLAS's
    # rounding (with one BLAS thread on one machine 0.03 short); restarted from where it stopped (a fresh
    # quasi-Newton model) until a restart gains nothing, it converges whatever the thread count.
    for _ in range(10):
        res = minimize(
            cost, z, jac=jac, constraints=cons, method="SLSQP", options={"ftol": 1e-12, "maxiter": 1000}
        )
        assert res.success or res.status == 8, res.message  # 8: stopped at SLSQP's precision limit
        assert min(np.min(con["fun"](res.x)) for con in cons) > -1e-7
        if res.fun > best - 1e-9:
            break
        z, best = res.x, min(best, res.fun)
    return -100.0 * min(best, res.fun)


@pytest.mark.parametrize("s", [-0.9, -0.3, -0.02, 0.02, 0.5, 1.0])
def test_exact_per_context_optimum_agrees_with_an_independent_optimiser(task, s):
    optima = task.mode_optima(np.array([[s]]))
    for label in MODES:
        # SLSQP may end up to 1e-7 outside each of its 3 slack constraints: 3 × 1e4 × 1e-7 = 3e-3 in reward.
        assert optima[label][0][0] == pytest.approx(slack_optimum(task, label, s), rel=1e-6, abs=3e-3)
    reward, weights, mode = task.optimum(np.array([[s]]))
    assert reward[0] == max(r[0] for r, _ in optima.values())
    assert mode[0] == ("+-" if s < 0 else "-+")
    assert task.mode_of(weights)[0] == mode[0]
    # The same context as a plain via-point task with that via point: the same optimum.
    assert task.task_at(s).optimum().reward == pytest.approx(reward[0], rel=1e-12)


def test_best_mode_jumps_at_the_threshold(task):
    grid = task.context_grid(200)
    _, weights, mode = task.optimum(grid)
    below = grid[:, 0] < task.threshold()
    assert set(mode[below]) == {"+-"} and set(mode[~below]) == {"-+"}
    # "+-" worsens continuously with s; "-+" does not change.
    optima = task.mode_optima(grid)
    assert np.all(np.diff(optima["+-"][0]) < 0)
    np.testing.assert_allclose(optima["-+"][0], optima["-+"][0][0], rtol=1e-10)
    # The optimal action jumps: the largest step between neighbouring contexts is at the threshold.
    steps = np.linalg.norm(np.diff(weights, axis=0), axis=1)
    assert np.argmax(steps) == np.sum(below) - 1
    assert steps.max() > 100 * np.median(steps)


def test_evaluate_matches_the_plain_task_of_each_context(task):
    rng = np.random.default_rng(0)
    w = rng.normal(0, 2000, (5, 10))
    s = rng.uniform(-1, 1, (5, 1))
    expected = [task.task_at(float(si)).evaluate(wi)[0] for wi, si in zip(w, s[:, 0], strict=True)]
    np.testing.assert_allclose(task.evaluate(w, s), expected, rtol=1e-12)
    assert task.sample_contexts(7, rng).shape == (7, 1)


def test_bad_inputs_are_rejected(task):
    with pytest.raises(ValueError, match="one context per action"):
        task.evaluate(np.zeros((3, 10)), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="above zero"):
        ContextualViaPoint(shift=0.6)
    with pytest.raises(ValueError, match="context_range"):
        ContextualViaPoint(context_range=(1.0, -1.0))


def test_greedy_policy_takes_the_most_likely_options_mean(task):
    opt = HiREPS(10, context_dim=1, n_options=3, rng=0)
    contexts = np.array([[-0.5], [0.5]])
    actions, options = greedy_actions(opt, contexts)
    gating = opt.policy_.gating.log_probs(contexts)
    np.testing.assert_array_equal(options, np.argmax(gating, axis=1))
    expected = opt.policy_.option_means(contexts)[np.arange(2), options]
    np.testing.assert_array_equal(actions, expected)


def test_reproduce_contextual_writes_its_files(tmp_path, capsys):
    out = tmp_path / "ctx"
    flags = [
        "--samples-per-iteration",
        "50",
        "--total-samples",
        "150",
        "--grid",
        "21",
        "--keep-samples",
        "100",
    ]
    assert (
        main(
            [
                "reproduce",
                "contextual",
                "--out",
                str(out),
                "--trials",
                "2",
                "--workers",
                "1",
                "--quiet",
                *flags,
            ]
        )
        == 0
    )
    for name in ("summary.json", "config.json", "trials.npz", "records.csv", "contextual.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["methods"]) == {"versatile", "hireps", "reps"}
    grid = ContextualViaPoint().context_grid(21)
    assert summary["exact_optimum"]["all"] == pytest.approx(ContextualViaPoint().optimum(grid)[0].mean())
    with np.load(out / "trials.npz") as data:
        assert data["versatile/1/final_reward"].shape == (21,) and data["reps/0/final_mode"].dtype.kind == "U"
    assert "greedy E[R]" in capsys.readouterr().out


# ------------------------------------------------------------------------------------------------------
# Stored trials, --resume and --methods
# ------------------------------------------------------------------------------------------------------

CTX_FLAGS = [
    "--samples-per-iteration",
    "50",
    "--total-samples",
    "150",
    "--grid",
    "21",
    "--keep-samples",
    "100",
    "--trials",
    "2",
    "--workers",
    "1",
    "--quiet",
]


def _ctx(*args):
    return main(["reproduce", "contextual", *(str(a) for a in args)])


def _snapshot(directory):
    """Every file under ``directory``: relative path -> (content, mtime)."""
    return {
        str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def test_an_interrupted_contextual_run_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch):
    import hireps.experiments.contextual as ctx

    ref, out = tmp_path / "ref", tmp_path / "out"
    assert _ctx("--out", ref, *CTX_FLAGS, "--methods", "hireps,reps") == 0
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", "hireps,reps") == 0
    assert sorted(p.name for p in (out / "trials").glob("*.ckpt.npz")) == [
        "hireps-0.ckpt.npz",
        "hireps-1.ckpt.npz",
        "reps-0.ckpt.npz",
        "reps-1.ckpt.npz",
    ]
    # An interruption before the last two trials had finished, and before the final files were written:
    for name in (
        "trials/hireps-1.ckpt.npz",
        "trials/reps-0.ckpt.npz",
        "summary.json",
        "trials.npz",
        "records.csv",
    ):
        (out / name).unlink()
    real, calls = ctx.ContextualTrial.step, []

    def step(self, i):
        if i == 0:
            calls.append(self.opt)
        return real(self, i)

    monkeypatch.setattr(ctx.ContextualTrial, "step", step)
    assert _ctx("--resume", out, "--workers", "1", "--quiet") == 0
    assert len(calls) == 2  # hireps-1 and reps-0; the stored trials did not run again
    for name in ("trials.npz", "records.csv", "config.json"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    summaries = [json.loads((d / "summary.json").read_text()) for d in (ref, out)]
    for summary in summaries:
        del summary["trial_seconds"]
    assert summaries[0] == summaries[1]


def test_contextual_refuses_a_stored_result_of_another_job(tmp_path, capsys):
    out = tmp_path / "out"
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", "reps") == 0
    path = out / "trials" / "reps-1.ckpt.npz"
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays["meta"][()]))
    meta["job"]["seed"][1] = [7]  # another seed
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(path, allow_pickle=False, **arrays)
    (out / "summary.json").unlink()
    assert _ctx("--resume", out, "--workers", "1", "--quiet") == 2
    err = capsys.readouterr().err
    assert "reps-1.ckpt.npz" in err and "different job" in err
    assert not (out / "summary.json").exists()


def test_contextual_resume_refuses_conflicting_flags_and_changes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", "hireps,reps") == 0
    assert json.loads((out / "config.json").read_text())["settings"]["methods"] == ["hireps", "reps"]
    before = _snapshot(out)
    assert _ctx("--resume", out, "--methods", "reps,hireps") == 2
    assert (
        "--methods ['reps', 'hireps'] conflicts with the run's ['hireps', 'reps']" in capsys.readouterr().err
    )
    assert _ctx("--resume", out, "--grid", "11") == 2
    assert main(["reproduce", "degeneration", "--resume", str(out)]) == 2
    assert "'reproduce contextual', not 'reproduce degeneration'" in capsys.readouterr().err
    assert _snapshot(out) == before
    assert _ctx("--resume", out, "--methods", "hireps,reps", "--workers", "1", "--quiet") == 0  # agrees


@pytest.mark.parametrize(
    ("methods", "message"),
    [
        ("nope", "--methods names an unknown method 'nope'"),
        ("hireps,reps,hireps", "--methods gives method 'hireps' twice"),
        ("", "--methods gives no method"),
        ("hireps,,reps", "--methods holds an empty method name"),
    ],
)
def test_contextual_methods_are_checked_before_anything_is_written(tmp_path, capsys, methods, message):
    out = tmp_path / "out"
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", methods) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1  # one line
    assert not out.exists()


def test_contextual_runs_the_methods_asked_for_in_their_order(tmp_path):
    out = tmp_path / "out"
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", "reps,hireps") == 0
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["methods"]) == ["reps", "hireps"]
    assert [m["name"] for m in json.loads((out / "config.json").read_text())["methods"]] == ["reps", "hireps"]
    assert _ctx("--out", out, *CTX_FLAGS, "--methods", "reps", "--overwrite") == 0  # the old trials go
    assert sorted(p.name for p in (out / "trials").glob("*.ckpt.npz")) == [
        "reps-0.ckpt.npz",
        "reps-1.ckpt.npz",
    ]
    assert list(json.loads((out / "summary.json").read_text())["methods"]) == ["reps"]


def test_the_contexts_come_from_the_trials_own_task_generator():
    """One seeding rule: the optimiser, the task and the noise each draw from their own child of the trial's
    seed (before, the contexts came from the optimiser's generator)."""
    from hireps.experiments import streams
    from hireps.experiments.contextual import Contextual

    spec = Contextual(samples_per_iteration=10, total_samples=20, grid=5, methods=("reps",))
    seed = np.random.SeedSequence(4).spawn(1)[0]
    trial = spec.trial(spec.catalogue["reps"], 0, seed, None)
    drawn, sample = [], trial.task.sample_contexts
    trial.task.sample_contexts = lambda n, rng: drawn.append(sample(n, rng)) or drawn[-1]
    trial.step(0)
    np.testing.assert_array_equal(drawn[0], ContextualViaPoint().sample_contexts(10, streams(seed).task))
