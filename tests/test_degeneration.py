"""Changed via points against independent truth, option selection, and the degeneration experiment."""

import json

import numpy as np
import pytest
from scipy.optimize import minimize

from hireps.cli import main
from hireps.experiments import Job, get_config, run_trial, run_trials
from hireps.experiments.degeneration import Degeneration, blocked_via_points, select_option
from hireps.experiments.viapoint import ViaPointRun
from hireps.tasks import MODES, ViaPoint

SCALE = 1e3  # weights are ~1e3–1e4: SLSQP works on w / SCALE


def region_optimum(task, label, candidates):
    """Best reward of the mode ``label`` by SLSQP on the L1 problem with slack variables, no KKT system.

    ``candidates[k]`` is the single via point that the distance at via time k is measured to inside the mode
    (the problem is then convex: max −df Σ t_k − af ‖A w‖² s.t. |x_k − v_k| ≤ t_k and the mode's sides,
    with a "−" side closed to x ≤ 0 so that a supremum on the boundary is attained).
    """
    c = task._positions_basis[:, task.via_steps].T  # (m, d)
    a = task._accelerations_basis.T
    m, d = c.shape
    v = np.asarray(candidates, dtype=float)
    df, af = task.distance_factor, task.acceleration_factor

    def cost(z):
        w, t = SCALE * z[:d], z[d:]
        return (df * t.sum() + af * np.sum((a @ w) ** 2)) / 100.0

    def jac(z):
        w = SCALE * z[:d]
        return np.concatenate([2 * af * SCALE * a.T @ (a @ w), np.full(m, df)]) / 100.0

    rows = [task.via_times.index(0.25), task.via_times.index(0.75)]
    sign = np.array([1.0 if s == "+" else -1.0 for s in label])
    constraints = [
        {"type": "ineq", "fun": lambda z: z[d:] - (SCALE * c @ z[:d] - v)},
        {"type": "ineq", "fun": lambda z: z[d:] + (SCALE * c @ z[:d] - v)},
        {"type": "ineq", "fun": lambda z: sign * (SCALE * c[rows] @ z[:d])},
    ]
    z0 = np.concatenate([np.zeros(d), np.abs(v) + 1.0])
    res = minimize(
        cost, z0, jac=jac, constraints=constraints, method="SLSQP", options={"ftol": 1e-12, "maxiter": 1000}
    )
    # Status 8 ("positive directional derivative") is SLSQP stopping at its precision limit; the point must
    # still be feasible to 1e-7 (worth at most 1e4 × 1e-7 = 1e-3 in reward); the caller compares its value.
    assert res.success or res.status == 8, res.message
    assert min(np.min(con["fun"](res.x)) for con in constraints) > -1e-7
    return -100.0 * res.fun


def test_default_via_points_are_the_papers():
    task, explicit = ViaPoint(), ViaPoint(via_points={0.75: (0.2, -0.2), 0.25: (0.5, -0.5), 0.5: [0.0]})
    assert task.via_times == (0.25, 0.5, 0.75)
    assert task.via_choices == ((0.5, -0.5), (0.0,), (0.2, -0.2))
    w = np.random.default_rng(0).normal(0, 2000, (20, 10))
    np.testing.assert_array_equal(explicit.evaluate(w), task.evaluate(w))
    for label in MODES:
        assert explicit.mode_optima()[label].reward == task.mode_optima()[label].reward
        assert task.mode_optima()[label].feasible


def test_removing_a_via_point_makes_its_side_infeasible_and_keeps_the_other():
    paper = ViaPoint().mode_optima()
    changed = ViaPoint(via_points=blocked_via_points("+"))
    assert changed.via_choices[0] == (-0.5,)
    optima = changed.mode_optima()
    for label in ("-+", "--"):  # untouched: the same exact optimum
        assert optima[label].feasible
        assert optima[label].reward == pytest.approx(paper[label].reward, rel=1e-12)
        np.testing.assert_allclose(optima[label].weights, paper[label].weights, rtol=1e-9)
    for label in ("+-", "++"):  # no via point of their own at 0.25 s any more
        assert not optima[label].feasible
        assert optima[label].via_points[0] == 0.0  # held on the boundary of the mode
        assert optima[label].reward < paper[label].reward - 4000  # pays 1e4 × 0.5 for the missing point
    assert changed.optimum().label == "-+"
    assert changed.optimum().reward == pytest.approx(paper["-+"].reward, rel=1e-12)


@pytest.mark.parametrize(
    ("via_points", "candidates"),
    [
        # one side removed: the '+' modes are measured to −0.5 at 0.25 s
        (blocked_via_points("+"), {"+-": (-0.5, 0, -0.2), "-+": (-0.5, 0, 0.2), "++": (-0.5, 0, 0.2)}),
        # moved, unequal via points: "+" at 0.3 only, 0.05 at 0.5 s, and a fourth via time
        (
            {0.25: (0.3,), 0.5: (0.05,), 0.75: (0.2, -0.2), 1.0: (0.1,)},
            {"+-": (0.3, 0.05, -0.2, 0.1), "-+": (0.3, 0.05, 0.2, 0.1), "--": (0.3, 0.05, -0.2, 0.1)},
        ),
    ],
)
def test_mode_optima_agree_with_an_independent_optimiser(via_points, candidates):
    task = ViaPoint(via_points=via_points)
    optima = task.mode_optima()
    for label, v in candidates.items():
        assert optima[label].reward == pytest.approx(region_optimum(task, label, v), rel=1e-6, abs=1e-3)
        x = task.via_positions(optima[label].weights)[0]
        np.testing.assert_allclose(x, optima[label].via_points, atol=1e-9)


def test_bad_via_points_are_rejected_with_a_clear_message():
    bad = [
        ({0.25: (), 0.75: (0.2,)}, "no candidate"),
        ({0.25: (0.5,), 0.75: (0.2,), 2.0: (0.0,)}, "must lie in"),
        ({0.5: (0.0,), 0.75: (0.2,)}, "needs via points"),
        ({0.25: (0.5, 0.5), 0.75: (0.2,)}, "repeated"),
        ({0.25: (np.nan,), 0.75: (0.2,)}, "finite"),
        ({0.25: "0.5", 0.75: (0.2,)}, "sequence of numbers"),
        ([(0.25,)], r"\(time, candidates\)"),
        ({0.25: (0.5,), 0.75: (0.2,), 0.255: (0.0,)}, "control grid"),
    ]
    for via_points, message in bad:
        with pytest.raises(ValueError, match=message):
            ViaPoint(via_points=via_points)
    with pytest.raises(ValueError, match="side"):
        blocked_via_points("left")


def test_option_selection_picks_a_feasible_option_on_a_degenerate_case():
    optima = ViaPoint().mode_optima()
    # Three options: the best solution of the original task, a slightly worse "-+" one, and a "++" one.
    means = np.stack([optima["+-"].weights, 1.001 * optima["-+"].weights, optima["++"].weights])
    changed = ViaPoint(via_points=blocked_via_points("+"))
    index, reward, episodes = select_option(changed, means)
    assert index == 1 and changed.mode_of(means[index])[0] == "-+"
    assert reward == pytest.approx(changed.evaluate(means[1])[0])
    assert reward > changed.optimum().reward - 10
    assert episodes == 3
    assert select_option(changed, means[:1]) == (0, pytest.approx(changed.evaluate(means[0])[0]), 0)


TINY = Degeneration(samples_per_iteration=20, total_samples=100, recover_samples=60, keep_samples=40)


@pytest.mark.parametrize("method", ["hireps", "cmaes"])
def test_learning_phase_is_that_of_hireps_viapoint(method):
    seed, config = np.random.SeedSequence(3).spawn(2)[1], get_config(method)
    ours = run_trial(Job(TINY, config, 1, seed))
    theirs = run_trial(
        Job(ViaPointRun(samples_per_iteration=20, total_samples=100, keep_samples=40), config, 1, seed)
    )
    np.testing.assert_array_equal(ours.records["mean_reward"][:5], theirs.records["mean_reward"])
    assert ours.result["before"] == np.nanmax([theirs.records[f"best_{m}"][-1] for m in MODES])
    assert len(ours.records["selected_reward"]) == 5 + 3
    recover = ours.result["samples_to_recover"]
    assert recover is None or recover % 20 == 0  # whole iterations of 20, or 0 right after the change


def test_degeneration_results_do_not_depend_on_the_workers():
    spec = Degeneration(**{**TINY.__dict__, "trials": 2, "seed": 5, "methods": ("hireps", "reps")})
    one, two = run_trials(spec, workers=1, progress=False), run_trials(spec, workers=2, progress=False)
    assert [(o.method, o.trial) for o in one] == [("hireps", 0), ("hireps", 1), ("reps", 0), ("reps", 1)]
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a.records["selected_reward"], b.records["selected_reward"])
        assert a.result == b.result
    for o in one:  # the blocked side is the one the selected solution used before the change
        assert o.result["blocked"] == o.result["before_mode"][0]
        assert (o.result["selection_episodes"] == 0) == (o.method == "reps")


def test_reproduce_degeneration_writes_its_files(tmp_path, capsys):
    out = tmp_path / "deg"
    flags = ["--samples-per-iteration", "20", "--total-samples", "60", "--recover-samples", "40"]
    assert (
        main(
            [
                "reproduce",
                "degeneration",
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
    for name in ("summary.json", "config.json", "trials.csv", "records.csv", "degeneration.png"):
        assert (out / name).stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["methods"]) == {"versatile", "hireps", "reps", "cmaes"}
    assert summary["methods"]["reps"]["selection_episodes"]["mean"] == 0
    assert summary["methods"]["hireps"]["selection_episodes"]["mean"] >= 4  # one episode per option
    assert len((out / "trials.csv").read_text().splitlines()) == 1 + 8
    printed = capsys.readouterr().out
    assert "samples to" in printed and "recovered: within 2.0 of the changed task's exact optimum" in printed


# ------------------------------------------------------------------------------------------------------
# Stored trials and --resume
# ------------------------------------------------------------------------------------------------------

DEG_FLAGS = [
    "--samples-per-iteration",
    "20",
    "--total-samples",
    "60",
    "--recover-samples",
    "40",
    "--trials",
    "2",
    "--workers",
    "1",
    "--quiet",
]


def _deg(*args):
    return main(["reproduce", "degeneration", *(str(a) for a in args)])


def _snapshot(directory):
    """Every file under ``directory``: relative path -> (content, mtime)."""
    return {
        str(p.relative_to(directory)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(directory.rglob("*"))
        if p.is_file()
    }


def _same_files(a, b, names):
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    # summary.json but for the trials' wall seconds
    summaries = [json.loads((d / "summary.json").read_text()) for d in (a, b)]
    assert [{k: v for k, v in s.items() if k != "trial_seconds"} for s in summaries[:1]] == [
        {k: v for k, v in summaries[1].items() if k != "trial_seconds"}
    ]


def test_an_interrupted_degeneration_run_resumes_to_the_uninterrupted_files(tmp_path, monkeypatch):
    import hireps.experiments.degeneration as deg

    ref, out = tmp_path / "ref", tmp_path / "out"
    methods = ["--methods", "versatile,hireps,cmaes"]
    assert _deg("--out", ref, *DEG_FLAGS, *methods) == 0

    real, calls, stop_at = deg.Degeneration.trial, [], [3]

    def trial(self, method, k, seed, threads):
        built, name = real(self, method, k, seed, threads), (method.name, k)
        step = built.step

        def first_step(i):
            if i == 0:
                if len(calls) == stop_at[0]:
                    raise KeyboardInterrupt  # the run is stopped in its 4th trial
                calls.append(name)
            return step(i)

        built.step = first_step
        return built

    monkeypatch.setattr(deg.Degeneration, "trial", trial)
    assert _deg("--out", out, *DEG_FLAGS, *methods) == 130  # interrupted: exit status 130
    assert not (out / "summary.json").exists()
    stored = sorted(p.name for p in (out / "trials").glob("*.ckpt.npz"))
    assert stored == ["hireps-0.ckpt.npz", "versatile-0.ckpt.npz", "versatile-1.ckpt.npz"]

    calls.clear()
    stop_at[0] = -1
    assert _deg("--resume", out, "--workers", "1", "--quiet") == 0
    assert calls == [("hireps", 1), ("cmaes", 0), ("cmaes", 1)]  # the stored trials did not run again
    _same_files(ref, out, ["records.csv", "trials.npz", "config.json"])
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["methods"]) == ["versatile", "hireps", "cmaes"]


def test_degeneration_refuses_a_stored_result_of_another_job(tmp_path, capsys):
    out = tmp_path / "out"
    assert _deg("--out", out, *DEG_FLAGS, "--methods", "reps") == 0
    trials = out / "trials"
    (trials / "reps-1.ckpt.npz").write_bytes((trials / "reps-0.ckpt.npz").read_bytes())  # trial 0's as 1's
    (out / "summary.json").unlink()
    before = {k: v[0] for k, v in _snapshot(out).items()}
    assert _deg("--resume", out, "--workers", "1", "--quiet") == 2
    err = capsys.readouterr().err
    assert "reps-1.ckpt.npz" in err and "different job" in err
    assert {k: v[0] for k, v in _snapshot(out).items()} == before  # nothing written but the same config.json
    # A fresh run into the directory is refused; with --overwrite it starts over.
    assert _deg("--out", out, *DEG_FLAGS, "--methods", "reps") == 2
    assert f"{out} holds a reproduce degeneration run" in capsys.readouterr().err
    assert _deg("--out", out, *DEG_FLAGS, "--methods", "reps", "--overwrite") == 0
    assert (out / "summary.json").exists()


def test_degeneration_resume_refuses_conflicting_flags_and_changes_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    assert _deg("--out", out, *DEG_FLAGS, "--methods", "reps") == 0
    before = _snapshot(out)
    assert _deg("--resume", out, "--trials", "3") == 2
    assert "--trials 3 conflicts with the run's 2" in capsys.readouterr().err
    assert _deg("--resume", out, "--methods", "reps,cmaes") == 2
    assert _deg("--resume", out, "--out", tmp_path / "elsewhere") == 2
    assert main(["reproduce", "contextual", "--resume", str(out)]) == 2
    assert "'reproduce degeneration', not 'reproduce contextual'" in capsys.readouterr().err
    assert main(["viapoint", "--resume", str(out)]) == 2
    assert _deg("--resume", tmp_path / "none") == 2
    assert _snapshot(out) == before
    assert not (tmp_path / "elsewhere").exists() and not (tmp_path / "none").exists()
    assert _deg("--resume", out, "--trials", "2", "--workers", "1", "--quiet") == 0  # an agreeing flag: fine


def test_a_stored_trial_result_round_trips_exactly(tmp_path):
    """A finished trial's checkpoint holds its result: JSON scalars of every type and arrays of any dtype,
    read back as they were (a resumed run takes finished trials from there)."""
    from hireps.experiments import engine

    class Trial(engine.Trial):
        iterations, opt = (
            1,
            get_config("reps").build(2, np.zeros(2), np.eye(2), 4, 0, np.random.default_rng(0)),
        )

        def step(self, i):
            return {"selected_reward": 0.1, "mean_reward": 0.2, "n_options": 1}

        def finish(self):
            plain = {"name": "a", "count": 3, "value": 0.1 + 0.2, "missing": None, "flag": True}
            arrays = {"curve": np.array([np.nan, 1 / 3]), "modes": np.array(["+-", "-+"])}
            return {**plain, **arrays, "scalar": np.float64(2 / 3)}

    class Spec(Degeneration):
        def trial(self, method, k, seed, threads):
            return Trial()

    job = Job(Spec(), get_config("reps"), 0, np.random.SeedSequence(0))
    first, again = run_trial(job, tmp_path), run_trial(job, tmp_path)  # the second from the checkpoint
    for name, value in first.result.items():
        back = again.result[name]
        if isinstance(value, np.ndarray):
            assert back.dtype == value.dtype and np.array_equal(
                back, value, equal_nan=value.dtype.kind == "f"
            )
        else:
            assert (
                type(back) is type(value if not isinstance(value, np.generic) else value.item())
                and back == value
            )
