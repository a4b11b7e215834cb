"""Minimisers for the tracker's criterion (thesis appendix A, section 7.3).

Three methods behind one call, :func:`minimize`:

``"sa"``  simplex simulated annealing (appendix A.4; Press et al., *Numerical Recipes*, ``amebsa``):
    Nelder-Mead moves (A.3) whose decisions see *fluctuated* values: every simplex vertex value gets
    ``+T * |log u|`` and every trial value ``-T * |log u|`` (``u ~ U(0, 1)``), so at temperature ``T``
    uphill moves are accepted with the Metropolis probability ``exp(-dE / T)`` (A.2).  The outer loop
    follows the schedule of equation (A.1), ``T_i = t / ln(i + 1)``; at each temperature the simplex
    iterates until the convergence test holds or ``iters_per_temp`` iterations have run.  Because
    (A.1) never reaches zero, a final stage at ``T = 0`` (plain Nelder-Mead, into which the method
    reduces exactly) polishes the best point found.  The best point ever evaluated is returned.
``"nm"``  plain Nelder-Mead (the same code at ``T = 0``).
``"cmaes"`` a population method: CMA-ES (Hansen's (mu/mu_w, lambda) with rank-one and rank-mu
    updates), written here, evaluating each generation in one objective call.

The objective is batched: ``f(X)`` with ``X (K, D) float64`` returns ``(K,) float64``, so the initial
simplex (``D + 1`` points, equation 7.2), a CMA-ES generation and, with ``speculative=True``, the
four candidate moves of one Nelder-Mead iteration (reflection, expansion, both contractions) are each
one renderer pass.  All randomness comes from ``np.random.default_rng(seed)``: a seed reproduces the
result bit for bit.  Parameters live in a box ``[lower, upper]`` (anatomical limits); candidates are
clipped into it.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from .errors import MocapError

METHODS = ("sa", "nm", "cmaes")


@dataclass
class AnnealOptions:
    """Settings of :func:`minimize` (all parsable from a dict, see :meth:`from_dict`).

    Attributes
    ----------
    method : "sa" | "nm" | "cmaes"
    max_evals : int, evaluation budget (points evaluated, not calls).
    ftol : float, convergence test: ``2 |f_hi - f_lo| / (|f_hi| + |f_lo| + eps) < ftol``.
    xtol : float, ... or the simplex's largest edge from the best vertex below ``xtol`` (parameter units).
    t_scale : float, the constant ``t`` of (A.1) as a multiple of the spread (std) of the criterion
        over the initial simplex; ``t0`` overrides it with an absolute value.
    n_temps : int, number of annealing temperatures before the ``T = 0`` polish.
    iters_per_temp : int, simplex iterations per temperature at most.
    speculative : bool, evaluate reflection, expansion and both contractions in one call.
    popsize : int or None, CMA-ES lambda (default ``4 + floor(3 ln D)``).
    seed : int
    """

    method: str = "sa"
    max_evals: int = 400
    ftol: float = 1e-4
    xtol: float = 1e-4
    t_scale: float = 0.5
    t0: float | None = None
    n_temps: int = 4
    iters_per_temp: int = 30
    speculative: bool = False
    popsize: int | None = None
    seed: int = 0

    @classmethod
    def from_dict(cls, d: dict | None) -> "AnnealOptions":
        """Options from a take file's ``"search"`` object; unknown keys are a MocapError."""
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise MocapError(f"unknown search option(s) {bad}; known: {sorted(names)}", where="search")
        opt = cls(**d)
        if opt.method not in METHODS:
            raise MocapError(f"search method {opt.method!r} is not one of {METHODS}", where="search.method")
        return opt


@dataclass
class MinimizeResult:
    """Outcome of :func:`minimize`.

    Attributes
    ----------
    x : (D,) float64 best point evaluated.  f : float, its value.
    n_evals : points evaluated.  n_calls : objective calls (renderer passes).
    n_iters : method iterations (simplex moves or generations).  converged : bool.
    trace : list of (n_evals, best f) after each iteration.
    """

    x: np.ndarray
    f: float
    n_evals: int
    n_calls: int
    n_iters: int
    converged: bool
    trace: list = field(default_factory=list)


class _Counted:
    """Wraps the batched objective: clips into the box, counts, remembers the best point ever seen."""

    def __init__(self, fun, lower, upper, max_evals):
        self.fun, self.lo, self.hi, self.max_evals = fun, lower, upper, max_evals
        self.n_evals = self.n_calls = 0
        self.best_x, self.best_f = None, np.inf

    def clip(self, X):
        return np.clip(X, self.lo, self.hi)

    def __call__(self, X):
        X = np.atleast_2d(X)
        f = np.asarray(self.fun(X), dtype=np.float64).reshape(len(X))
        self.n_evals += len(X)
        self.n_calls += 1
        f = np.where(np.isfinite(f), f, np.inf)
        i = int(np.argmin(f))
        if f[i] < self.best_f:
            self.best_f, self.best_x = float(f[i]), X[i].copy()
        return f

    @property
    def exhausted(self):
        return self.n_evals >= self.max_evals


def minimize(fun, x0, scale, lower=None, upper=None, options: AnnealOptions | None = None) -> MinimizeResult:
    """Minimise a batched criterion from ``x0``.

    Parameters
    ----------
    fun : callable ``(K, D) float64 -> (K,) float64``.
    x0 : (D,) starting point (the previous frame's pose parameters).
    scale : (D,) or float, initial step per parameter: the simplex is ``x0 + scale_i e_i`` (7.2);
        CMA-ES starts with ``sigma = 1`` in units of ``scale``.
    lower, upper : (D,) box limits (default unbounded).
    options : AnnealOptions.

    Returns
    -------
    MinimizeResult
    """
    opt = options or AnnealOptions()
    x0 = np.asarray(x0, dtype=np.float64).ravel()
    D = len(x0)
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (D,)).copy()
    lo = np.full(D, -np.inf) if lower is None else np.asarray(lower, float)
    hi = np.full(D, np.inf) if upper is None else np.asarray(upper, float)
    obj = _Counted(fun, lo, hi, opt.max_evals)
    rng = np.random.default_rng(opt.seed)
    if opt.method == "cmaes":
        it, conv, trace = _cmaes(obj, obj.clip(x0), scale, opt, rng)
    elif opt.method in ("sa", "nm"):
        it, conv, trace = _simplex_anneal(obj, obj.clip(x0), scale, opt, rng, anneal=opt.method == "sa")
    else:
        raise MocapError(f"search method {opt.method!r} is not one of {METHODS}")
    return MinimizeResult(obj.best_x, obj.best_f, obj.n_evals, obj.n_calls, it, conv, trace)


# ------------------------------------------------------------------ simplex annealing (appendix A)
def _initial_simplex(obj, x0, scale):
    """(D+1, D) vertices u_i = u_0 + lambda_i E_i (7.2), stepping inwards where a limit is hit."""
    D = len(x0)
    P = np.repeat(x0[None], D + 1, axis=0)
    step = scale.copy()
    flip = x0 + step > obj.hi
    step[flip] = -step[flip]
    P[1:] += np.diag(step)
    return obj.clip(P)


def _converged(y, P, ftol, xtol):
    lo, hi = np.min(y), np.max(y)
    rtol = 2.0 * abs(hi - lo) / (abs(hi) + abs(lo) + 1e-12)
    size = np.max(np.abs(P - P[np.argmin(y)]))
    return rtol < ftol or size < xtol


def _simplex_anneal(obj, x0, scale, opt, rng, anneal=True):
    """Nelder-Mead with thermal fluctuations (Press et al. amebsa) under the schedule (A.1)."""
    P = _initial_simplex(obj, x0, scale)
    y = obj(P)
    D = len(x0)
    if anneal:
        fin = y[np.isfinite(y)]
        t = opt.t0 if opt.t0 is not None else opt.t_scale * (float(np.std(fin)) if len(fin) > 1 else 0.0)
        temps = [t / np.log(i + 1.0) for i in range(1, opt.n_temps + 1)] + [0.0]
    else:
        temps = [0.0]
    trace, n_iter, conv = [], 0, False
    for T in temps:
        # a stage at T = 0 runs until convergence or the budget; annealing stages get iters_per_temp
        budget = opt.iters_per_temp if T > 0 else np.iinfo(np.int32).max
        if T == 0.0 and anneal:  # restart the polish simplex around the best point ever found
            P = _initial_simplex(obj, obj.best_x, 0.25 * scale)
            y = obj(P)
        for _ in range(budget):
            if obj.exhausted:
                return n_iter, conv, trace
            # (A.2) via fluctuations: vertices look worse by T|log u|, trials better by T|log u|
            yf = y + T * -np.log(rng.random(D + 1)) if T > 0 else y
            order = np.argsort(yf)
            P, y, yf = P[order], y[order], yf[order]
            if T == 0.0 and _converged(y, P, opt.ftol, opt.xtol):
                conv = True
                break
            if T > 0.0 and _converged(yf, P, opt.ftol, opt.xtol):
                break
            P, y = _nm_step(obj, P, y, yf, T, rng, opt.speculative)
            n_iter += 1
            trace.append((obj.n_evals, obj.best_f))
        if T == 0.0:
            break
    return n_iter, conv, trace


def _nm_step(obj, P, y, yf, T, rng, speculative):
    """One Nelder-Mead iteration (A.3-A.8) on a simplex sorted by fluctuated values ``yf``.

    Returns the new ``(P, y)`` (true values; fluctuations are redrawn every iteration).
    """
    w = len(P) - 1
    ua = P[:-1].mean(axis=0)                         # (A.3) centroid without the worst
    uw = P[w]

    def flu(v):  # trial values look better by T |log u| (Metropolis acceptance of uphill moves)
        return v - T * -np.log(rng.random(len(v))) if T > 0 else v

    cand = {"r": ua + (ua - uw)}                    # (A.4) alpha = 1
    if speculative:
        cand["e"] = cand["r"] + (cand["r"] - ua)     # (A.5) gamma = 1
        cand["ic"] = ua - 0.5 * (ua - uw)            # (A.6) beta = 0.5
        cand["oc"] = ua + 0.5 * (ua - uw)            # (A.7)
        keys = list(cand)
        X = obj.clip(np.array([cand[k] for k in keys]))
        vals = obj(X)
        fl = flu(vals)
        got = {k: (X[i], vals[i], fl[i]) for i, k in enumerate(keys)}
    else:
        xr = obj.clip(cand["r"][None])
        vr = obj(xr)
        got = {"r": (xr[0], vr[0], flu(vr)[0])}

    def get(k, x):
        if k not in got:
            xx = obj.clip(x[None])
            v = obj(xx)
            got[k] = (xx[0], v[0], flu(v)[0])
        return got[k]

    xr, vr, fr = got["r"]
    if fr < yf[0]:                                   # better than the best: try expanding
        xe, ve, fe = get("e", xr + (xr - ua))
        P[w], y[w] = (xe, ve) if fe < fr else (xr, vr)
        return P, y
    if fr < yf[w - 1]:                               # better than the second worst: accept
        P[w], y[w] = xr, vr
        return P, y
    if fr < yf[w]:                                   # between second worst and worst: outside
        xc, vc, fc = get("oc", ua + 0.5 * (ua - uw))
        ok = fc <= fr
    else:                                            # worse than the worst: inside contraction
        xc, vc, fc = get("ic", ua - 0.5 * (ua - uw))
        ok = fc < yf[w]
    if ok:
        P[w], y[w] = xc, vc
        return P, y
    # (A.8) shrink towards the best vertex, rho = 0.5 (the thesis's sign typo read as a contraction)
    P[1:] = obj.clip(P[0] + 0.5 * (P[1:] - P[0]))
    y[1:] = obj(P[1:])
    return P, y


# ------------------------------------------------------------------ CMA-ES (population method)
def _cmaes(obj, x0, scale, opt, rng):
    """(mu/mu_w, lambda)-CMA-ES in the coordinates ``z = (x - x0) / scale``; one call per generation."""
    D = len(x0)
    lam = opt.popsize or 4 + int(3 * np.log(D))
    mu = lam // 2
    wts = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    wts /= wts.sum()
    mueff = 1.0 / np.sum(wts ** 2)
    cc = (4 + mueff / D) / (D + 4 + 2 * mueff / D)
    cs = (mueff + 2) / (D + mueff + 5)
    c1 = 2 / ((D + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((D + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (D + 1)) - 1) + cs
    chiN = np.sqrt(D) * (1 - 1 / (4 * D) + 1 / (21 * D * D))
    m = np.zeros(D)
    sigma = 1.0
    C = np.eye(D)
    pc = np.zeros(D)
    ps = np.zeros(D)
    B, Dd = np.eye(D), np.ones(D)
    trace, gen, conv = [], 0, False
    f0 = obj(x0[None])
    while not obj.exhausted:
        n = min(lam, obj.max_evals - obj.n_evals)
        if n < 2:
            break
        Z = rng.standard_normal((n, D))
        Y = Z @ (B * Dd).T                          # ~ N(0, C)
        Xz = m + sigma * Y
        X = obj.clip(x0 + Xz * scale)
        Xz = (X - x0) / scale                       # the clipped points are what was evaluated
        f = obj(X)
        idx = np.argsort(f)[:min(mu, n)]
        w = wts[:len(idx)] / wts[:len(idx)].sum()
        m_old = m
        m = w @ Xz[idx]
        yw = (m - m_old) / sigma
        Cinv_half = (B / Dd) @ B.T
        ps = (1 - cs) * ps + np.sqrt(cs * (2 - cs) * mueff) * (Cinv_half @ yw)
        hsig = np.linalg.norm(ps) / np.sqrt(1 - (1 - cs) ** (2 * (gen + 1))) / chiN < 1.4 + 2 / (D + 1)
        pc = (1 - cc) * pc + hsig * np.sqrt(cc * (2 - cc) * mueff) * yw
        Yk = (Xz[idx] - m_old) / sigma
        C = ((1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (not hsig) * cc * (2 - cc) * C)
             + cmu * (Yk.T * w) @ Yk)
        sigma *= np.exp((cs / damps) * (np.linalg.norm(ps) / chiN - 1))
        C = (C + C.T) / 2
        ev, B = np.linalg.eigh(C)
        Dd = np.sqrt(np.maximum(ev, 1e-20))
        gen += 1
        trace.append((obj.n_evals, obj.best_f))
        spread = np.max(f) - np.min(f)
        if sigma * np.max(Dd) * np.max(scale) < opt.xtol or \
                2 * spread / (abs(np.max(f)) + abs(np.min(f)) + 1e-12) < opt.ftol * 0.1:
            conv = True
            break
    del f0
    return gen, conv, trace
