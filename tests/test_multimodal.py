"""The CEC 2013 niching suite: known optima, the box extension, and the peak ratio."""

import math

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from hireps.tasks.multimodal import SUITE, MultimodalFunction, found_optima, get_function, peak_ratio

KEYS = ("F1", "F2", "F3", "F4", "F5", "F6", "F7", "F10")

# Functions whose global optima are closer to each other than twice the niche radius (but farther than it):
# Shubert's pairs are about 0.88 apart with r = 0.5, Vincent's first two rows about 0.29 apart with r = 0.2.
CLOSE_OPTIMA = {"F6", "F7"}


def ids(fn: MultimodalFunction) -> str:
    return fn.key


def test_suite_holds_f1_to_f7_and_f10_in_order_and_get_function_finds_each():
    assert tuple(fn.key for fn in SUITE) == KEYS
    for key, fn in zip(KEYS, SUITE, strict=True):
        assert get_function(key) is fn
        assert fn.lower.shape == fn.upper.shape == (fn.dim,)


@pytest.mark.parametrize("key", ["F8", "F11", "f1", "", "F1 five-uneven-peak trap"])
def test_get_function_rejects_unknown_keys(key):
    with pytest.raises(ValueError, match="unknown function"):
        get_function(key)


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_global_optima_are_n_optima_points_in_the_box_with_value_f_star(fn):
    optima = fn.global_optima()
    assert optima.shape == (fn.n_optima, fn.dim)
    assert np.all(optima >= fn.lower) and np.all(optima <= fn.upper)
    np.testing.assert_allclose(fn.raw(optima), fn.optimum_value, rtol=0, atol=1e-8)


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_global_optima_are_farther_apart_than_two_radii_or_one_radius_for_shubert_and_vincent(fn):
    optima = fn.global_optima()
    if fn.n_optima == 1:
        return
    closest = pdist(optima).min()
    if fn.key in CLOSE_OPTIMA:
        assert fn.radius < closest < 2 * fn.radius  # the exception is real: closer than 2r, but beyond r
    else:
        assert closest > 2 * fn.radius


def test_global_optima_match_the_closed_forms_where_there_are_some():
    np.testing.assert_array_equal(get_function("F1").global_optima(), [[0.0], [30.0]])
    np.testing.assert_allclose(get_function("F2").global_optima()[:, 0], [0.1, 0.3, 0.5, 0.7, 0.9], atol=1e-6)
    assert np.min(np.linalg.norm(get_function("F4").global_optima() - [3.0, 2.0], axis=1)) < 1e-6
    # Vincent: sin(10 log x) = 1 at x = exp((π/2 + 2πk) / 10), six of them in [0.25, 10] per axis.
    rows = np.exp((np.pi / 2 + 2 * np.pi * np.arange(-2, 4)) / 10)
    expected = np.array([[a, b] for a in rows for b in rows])
    np.testing.assert_allclose(get_function("F7").global_optima(), expected, atol=1e-6)
    # Modified Rastrigin: cos(2π k x) = −1 at x = (2m + 1) / (2k), k = 3 and 4.
    xs, ys = np.array([1, 3, 5]) / 6, np.array([1, 3, 5, 7]) / 8
    expected = np.array([[a, b] for a in xs for b in ys])
    np.testing.assert_allclose(get_function("F10").global_optima(), expected, atol=1e-6)


def test_global_optima_returns_a_copy_that_cannot_corrupt_the_cache():
    fn = get_function("F4")
    first = fn.global_optima()
    first[:] = 0.0
    np.testing.assert_allclose(fn.raw(fn.global_optima()), fn.optimum_value, atol=1e-8)


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_random_points_in_the_box_never_exceed_f_star(fn):
    rng = np.random.default_rng(0)
    x = rng.uniform(fn.lower, fn.upper, (10_000, fn.dim))
    assert np.max(fn.raw(x)) <= fn.optimum_value + 1e-9


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_evaluate_is_raw_inside_and_below_the_projection_outside_the_box(fn):
    rng = np.random.default_rng(1)
    width = fn.upper - fn.lower
    inside = rng.uniform(fn.lower, fn.upper, (200, fn.dim))
    np.testing.assert_array_equal(fn.evaluate(inside), fn.raw(inside))
    outside = rng.uniform(fn.lower - width, fn.upper + width, (2000, fn.dim))
    outside = outside[np.any((outside < fn.lower) | (outside > fn.upper), axis=1)]
    assert outside.shape[0] > 100
    assert np.all(fn.evaluate(outside) < fn.raw(fn.clip(outside)))
    # Even just outside an optimum, the extension is worse than the optimum itself.
    optimum = fn.global_optima()[:1]
    assert np.all(fn.evaluate(optimum + 1e-6 * np.sign(optimum - fn.init_mean())) <= fn.optimum_value)


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_init_mean_is_the_box_centre_and_init_cov_covers_the_box(fn):
    np.testing.assert_allclose(fn.init_mean(), (fn.lower + fn.upper) / 2)
    cov = fn.init_cov()
    assert cov.shape == (fn.dim, fn.dim)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), (fn.upper - fn.lower) / 2)
    np.testing.assert_array_equal(cov, np.diag(np.diag(cov)))


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_peak_ratio_of_the_exact_optima_is_one(fn):
    optima = fn.global_optima()
    assert peak_ratio(fn, optima, 1e-4) == 1.0
    assert found_optima(fn, optima[::-1], 1e-4) == fn.n_optima


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_peak_ratio_of_duplicates_of_one_optimum_is_one_over_n_optima(fn):
    optimum = fn.global_optima()[-1]
    assert peak_ratio(fn, np.tile(optimum, (50, 1)), 1e-4) == 1 / fn.n_optima


@pytest.mark.parametrize("fn", SUITE, ids=ids)
def test_peak_ratio_of_a_point_off_by_more_than_the_accuracy_is_zero(fn):
    optimum = fn.global_optima()[:1]
    point = fn.clip(optimum + 1e-3 * (fn.init_mean() - optimum))
    gap = float(fn.optimum_value - fn.raw(point)[0])
    assert gap > 0
    assert peak_ratio(fn, point, gap / 2) == 0.0
    assert peak_ratio(fn, point, 2 * gap) == 1 / fn.n_optima


def test_peak_ratio_counts_solutions_within_the_radius_of_a_better_one_once():
    fn = get_function("F7")  # r = 0.2; f depends on x only through log x, so small moves keep it high
    best = fn.global_optima()[-1]  # (≈9.77, ≈9.77): the widest peak
    near = best + np.array([0.1, 0.0])
    far = best - np.array([0.25, 0.0])
    assert fn.optimum_value - fn.raw(np.array([near, far])).min() < 0.05
    assert found_optima(fn, [near, best], 0.05) == 1
    assert found_optima(fn, [near], 0.05) == 1
    assert found_optima(fn, [far, best, near], 0.05) == 2  # `far` is more than r from `best`


def test_peak_ratio_clips_solutions_to_the_box():
    fn = get_function("F1")
    assert peak_ratio(fn, [[-5.0], [31.0]], 1e-6) == 1.0


def test_peak_ratio_never_exceeds_one_even_with_a_huge_accuracy():
    fn = get_function("F3")
    spread = np.linspace(0, 1, 101)[:, None]  # 0.01 apart: every point is a new seed
    assert found_optima(fn, spread, 1e9) == 1
    assert peak_ratio(fn, spread, 1e9) == 1.0


def test_peak_ratio_of_no_solutions_is_zero():
    for fn in SUITE:
        assert peak_ratio(fn, np.empty((0, fn.dim)), 1e-4) == 0.0


@pytest.mark.parametrize(
    "points",
    [np.zeros(2), np.zeros((3, 3)), np.zeros((2, 1)), [[np.nan, 0.0]], [[0.0, np.inf]], np.zeros((1, 2, 2))],
    ids=["1-D", "wrong-dim", "dim-1", "nan", "inf", "3-D"],
)
def test_bad_points_raise_value_error_everywhere(points):
    fn = get_function("F4")
    for method in (fn.raw, fn.evaluate, fn.clip):
        with pytest.raises(ValueError):
            method(points)
    with pytest.raises(ValueError):
        peak_ratio(fn, points, 1e-4)


def test_raw_refuses_points_outside_the_box():
    fn = get_function("F7")  # log of x <= 0 would otherwise be NaN
    with pytest.raises(ValueError, match="box"):
        fn.raw([[0.1, 1.0]])
    assert np.isfinite(fn.evaluate([[-1.0, 1.0]])).all()


@pytest.mark.parametrize("accuracy", [-1e-4, math.nan, math.inf])
def test_bad_accuracy_raises_value_error(accuracy):
    fn = get_function("F2")
    with pytest.raises(ValueError, match="accuracy"):
        peak_ratio(fn, fn.global_optima(), accuracy)
