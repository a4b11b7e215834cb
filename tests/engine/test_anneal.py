"""Appendix A minimisers on closed-form functions."""
import numpy as np
import pytest

from mocap_addon.anneal import AnnealOptions, minimize
from mocap_addon.errors import MocapError


def rosen(X):
    return (1 - X[:, 0]) ** 2 + 100 * (X[:, 1] - X[:, 0] ** 2) ** 2


def tilted_double_well(X):
    """Local minimum near x=+0.96 (f=0.29), global near x=-1.04 (f=-0.31), barrier ~0.7 high."""
    return (X[:, 0] ** 2 - 1) ** 2 + 0.3 * X[:, 0] + X[:, 1] ** 2


@pytest.mark.parametrize("method", ["nm", "sa", "cmaes"])
def test_rosenbrock(method):
    r = minimize(rosen, [-1.2, 1.0], 0.5,
                 options=AnnealOptions(method=method, max_evals=3000, ftol=1e-12, xtol=1e-8, seed=1))
    assert np.allclose(r.x, [1, 1], atol=1e-3), r
    assert r.n_evals <= 3000


def test_annealing_escapes_local_minimum_where_nelder_mead_does_not():
    wins_sa = wins_nm = 0
    for s in range(10):
        o = dict(max_evals=800, seed=s, n_temps=6, iters_per_temp=40)
        sa = minimize(tilted_double_well, [1.5, 0.5], 0.3, options=AnnealOptions(method="sa", **o))
        nm = minimize(tilted_double_well, [1.5, 0.5], 0.3, options=AnnealOptions(method="nm", **o))
        wins_sa += sa.x[0] < 0
        wins_nm += nm.x[0] < 0
    assert wins_nm == 0
    assert wins_sa >= 8


def test_seeded_reproducible_and_batched():
    calls = []

    def f(X):
        calls.append(len(X))
        return rosen(X)

    o = AnnealOptions(method="sa", max_evals=300, seed=7)
    a = minimize(f, [0.0, 0.0], 0.5, options=o)
    b = minimize(rosen, [0.0, 0.0], 0.5, options=o)
    c = minimize(rosen, [0.0, 0.0], 0.5, options=AnnealOptions(method="sa", max_evals=300, seed=8))
    assert np.array_equal(a.x, b.x) and a.f == b.f
    assert not np.array_equal(a.x, c.x)
    assert calls[0] == 3                      # the whole initial simplex in one call
    assert a.n_evals == sum(calls) and a.n_calls == len(calls)
    p = minimize(rosen, [0.0, 0.0], 0.5, options=AnnealOptions(method="cmaes", max_evals=300, popsize=12))
    assert p.n_evals / p.n_calls > 10         # whole generations per call


def test_speculative_moves_one_call_per_iteration():
    r = minimize(rosen, [-1.2, 1.0], 0.5,
                 options=AnnealOptions(method="nm", speculative=True, max_evals=4000, ftol=1e-12, xtol=1e-8))
    assert np.allclose(r.x, [1, 1], atol=1e-3)
    assert r.n_calls < r.n_evals / 2.5


def test_box_limits_respected():
    seen = []

    def f(X):
        seen.append(X.copy())
        return np.sum((X - 5.0) ** 2, axis=1)

    for m in ("sa", "nm", "cmaes"):
        r = minimize(f, [0.0, 0.0], 1.0, lower=[-1, -1], upper=[1, 2], options=AnnealOptions(method=m))
        assert np.allclose(r.x, [1, 2], atol=1e-2)
    allx = np.concatenate(seen)
    assert allx[:, 0].max() <= 1 and allx[:, 1].max() <= 2


def test_options_from_dict_rejects_unknown_keys():
    assert AnnealOptions.from_dict({"method": "cmaes", "max_evals": 50}).method == "cmaes"
    with pytest.raises(MocapError, match="maxevals"):
        AnnealOptions.from_dict({"maxevals": 50})
    with pytest.raises(MocapError, match="method"):
        AnnealOptions.from_dict({"method": "bfgs"})
