"""Work budgets (issue 18, items 2 and 3): counted in iterations and factorisations, never in seconds.

* The same input gives the same field and status on an idle and on a loaded machine: a clock that
  runs fast (every reading a thousand seconds after the last) changes nothing.
* A fallback's field replaces the local one only when its whole-mesh KKT residual is lower.
"""
import time

import numpy as np
import pytest

import lqh
from lqh.core.energy import kkt_residual
from lqh.solvers.base import Outcome
from lqh.solvers.local import LocalBackend, lam_for_radius
from lqh.solvers.osqp_backend import OSQPBackend


@pytest.fixture(scope="module")
def sphere():
    return lqh.icosphere(3)


def slow_clock(monkeypatch):
    """Every reading of time.perf_counter / time.monotonic is 1000 s after the previous one."""
    now = [0.0]

    def tick():
        now[0] += 1000.0
        return now[0]
    monkeypatch.setattr(time, "perf_counter", tick)
    monkeypatch.setattr(time, "monotonic", tick)


def outcome(res):
    return res.status, res.solver, res.objective, res.iterations, res.support.tolist()


def test_a_slow_clock_changes_nothing_in_a_long_feature_sign_search(sphere, monkeypatch):
    """PDAS cut short (3 iterations), so the run goes on in feature-sign search past max_iter: only
    its iteration budget may end it, not the time it took (a 60 s wall-clock budget did)."""
    V, F = sphere
    lam = lam_for_radius(lqh.LocalizedField(V, F).E, 0, 1.0, 0.5)

    def solve():
        field = lqh.LocalizedField(V, F)
        field._backends["local"] = LocalBackend(max_iter=3, pdas_iter=2)
        return field.solve([0], [1.0], lam)
    real = solve()
    assert real.status == "solved" and real.solver == "local" and real.iterations > 3
    slow_clock(monkeypatch)
    assert outcome(solve()) == outcome(real)


def test_a_slow_clock_changes_nothing_in_the_osqp_fallback(sphere, monkeypatch):
    """The local solver out of budget, so whole-mesh OSQP answers, and its first attempt is spoilt
    (its iterate moved by 1%), so it retries at a tightened tolerance: the retries share an
    iteration budget, which a slow clock does not touch (a time limit shared between them did)."""
    V, F = sphere
    attempts = []
    real_setup = OSQPBackend._setup

    def spoiling_setup(self, prob, q):
        real_setup(self, prob, q)
        real_solve = self._solver.solve

        def solve(**kw):
            r = real_solve(**kw)
            attempts.append(r.info.iter)
            if len(attempts) % 2 == 1:                # the first attempt of each of the two runs
                r.x[:] *= 1.01
            return r
        self._solver.solve = solve
    monkeypatch.setattr(OSQPBackend, "_setup", spoiling_setup)

    def solve():
        field = lqh.LocalizedField(V, F)
        field._backends["local"] = LocalBackend(max_iter=1, pdas_iter=1, fs_iter=1)
        return field.solve([0, 40], [1.0, -0.5], 3e4)
    real = solve()
    assert real.status == "solved_fallback" and len(attempts) == 2
    slow_clock(monkeypatch)
    again = solve()
    assert len(attempts) == 4
    assert outcome(again) == outcome(real)
    np.testing.assert_array_equal(again.u, real.u)


def test_osqp_iteration_budget_is_for_the_whole_solve(sphere, monkeypatch):
    """Found running `lqh deform` on armadillo: a fallback took three times its limit, given in full to
    each of its three attempts. The attempts share the budget (here: 40 iterations an attempt, 60 in all)."""
    from types import SimpleNamespace
    from lqh.solvers import osqp_backend
    V, F = sphere
    prob = lqh.LocalizedField(V, F).problem([0], [1.0], 3e4)
    calls = []

    class FakeOSQP:                              # never certified: u = 0 off the handle
        def solve(self, raise_error=False):
            calls.append("solve")
            k = len(prob.free)
            return SimpleNamespace(x=np.zeros(2 * k), y=np.zeros(2 * k), info=SimpleNamespace(iter=40))

        def update_settings(self, **kw):
            calls.append(kw)

    monkeypatch.setattr(osqp_backend, "refine_support", lambda prob, u: (u, None))
    backend = OSQPBackend(max_iter=60)
    monkeypatch.setattr(backend, "_setup", lambda p, q: setattr(backend, "_solver", FakeOSQP())
                        or setattr(backend, "_key", p.key) or setattr(backend, "_c_op", p.Q[p.free][:, p.C]))
    out = backend.solve(prob)
    assert out.status == "inaccurate" and out.iterations == 80
    assert calls.count("solve") == 2                      # 40, then the 20 left, then no more
    budgets = [kw["max_iter"] for kw in calls if isinstance(kw, dict) and "max_iter" in kw]
    assert budgets == [20, 60]                            # the rest for the second, then restored


def _short_of_tol(real_solve, factor):
    """A local backend that converges short of tol: its field, moved off the optimum by ``factor``."""
    def solve(self, prob):
        out = real_solve(self, prob)
        u = out.u.copy()
        u[out.support] *= factor
        return Outcome(u, out.iterations, "inaccurate", "KKT residual above tol (ill-conditioned support system)",
                       kkt=None, support=out.support)
    return solve


@pytest.mark.parametrize("local_better", [True, False])
def test_the_fallback_replaces_the_local_field_only_when_its_residual_is_lower(sphere, monkeypatch, local_better):
    """Neither field certified: the one with the lower whole-mesh KKT residual is kept, whichever it is."""
    V, F = sphere
    ref = lqh.LocalizedField(V, F).solve([0], [1.0], 3e4)
    prob = lqh.LocalizedField(V, F).problem([0], [1.0], 3e4)
    real_local = LocalBackend.solve
    monkeypatch.setattr(LocalBackend, "solve", _short_of_tol(real_local, 1.0 + 1e-4))
    worse = ref.u.copy()
    worse[ref.support] *= 1.0 + (1e-2 if local_better else 1e-6)
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: Outcome(worse.copy(), 10, "inaccurate",
                                                                         "OSQP reached its iteration budget"))
    field = lqh.LocalizedField(V, F)
    res = field.solve([0], [1.0], 3e4)
    r_local = kkt_residual(prob.Q, prob.w, prob.lam, np.where(np.isin(np.arange(len(V)), ref.support),
                                                               ref.u * (1 + 1e-4), ref.u), prob.free)
    r_fb = kkt_residual(prob.Q, prob.w, prob.lam, worse, prob.free)
    assert (r_local < r_fb) == local_better                 # the set-up is what the case says
    assert res.status == "inaccurate"
    assert res.kkt_residual == pytest.approx(min(r_local, r_fb), rel=1e-9)
    assert ("the osqp fallback did worse" in res.solver) == local_better
    assert res.solver.startswith("osqp (fallback") != local_better


def test_no_fallback_above_its_mesh_size(sphere, monkeypatch):
    """Above FALLBACK_MAX_FREE free vertices the whole-mesh OSQP fallback is not run (found on the
    horse, 48k vertices: 20,000 OSQP iterations ended at KKT 2e6, far from the optimum): the local
    field is reported with its own residual and a message that says why no fallback ran. At or
    below the size the fallback runs as before."""
    import lqh.core.fields
    V, F = sphere
    ref = lqh.LocalizedField(V, F).solve([0], [1.0], 3e4)
    monkeypatch.setattr(LocalBackend, "solve", _short_of_tol(LocalBackend.solve, 1.0 + 1e-4))
    calls = []
    monkeypatch.setattr(OSQPBackend, "solve", lambda self, prob: calls.append(1) or Outcome(
        ref.u.copy(), 10, "solved", "", kkt=ref.kkt_residual))
    free = len(V) - 1
    monkeypatch.setattr(lqh.core.fields, "FALLBACK_MAX_FREE", free - 1)
    res = lqh.LocalizedField(V, F).solve([0], [1.0], 3e4)
    assert not calls and res.status == "inaccurate" and res.solver == "local"
    assert f"no OSQP fallback on {free:,} free vertices" in res.message
    monkeypatch.setattr(lqh.core.fields, "FALLBACK_MAX_FREE", free)
    res = lqh.LocalizedField(V, F).solve([0], [1.0], 3e4)
    assert calls == [1] and res.status == "solved_fallback"


def test_a_bad_warm_start_restarts_cold_once_it_has_spent_a_cold_solve(monkeypatch):
    """Warm is never slower than cold by more than the cold solve itself: a deliberately bad warm start
    (the optimum with its signs and values reversed, and lam 10% away) spends the last cold solve's
    work (iterations and factorisations, not seconds), then solves cold. Without the restart it took
    58 iterations and 17 factorisations here, against the cold solve's 3 and 2."""
    V, F = lqh.icosphere(4)
    field = lqh.LocalizedField(V, F, solver="local")
    backend = field.backend("local")
    lam = lam_for_radius(field.E, 0, 1.0, 0.8)
    cold = field.solve([0], [1.0], lam)
    assert cold.status == "solved" and not backend.restarted_cold
    S, s, x, p0 = backend._warm[:4]
    backend._warm = (S, -s, -x, p0, lam / 1.1) + backend._warm[5:]
    res = field.solve([0], [1.0], lam)
    assert backend.restarted_cold
    assert res.status == "solved" and res.objective == pytest.approx(cold.objective, rel=1e-12)
    np.testing.assert_array_equal(res.support, cold.support)
    cost = backend._cost(cold.iterations, cold.factorizations)
    # the warm work (at most the cold cost plus one step) and a cold solve's
    assert res.factorizations <= 2 * cold.factorizations + 1
    assert backend._cost(res.iterations, res.factorizations) <= 2 * cost + 1.5
    # a good warm start does not restart
    res = field.solve([0], [1.05], lam * 1.05)
    assert res.status == "solved" and not backend.restarted_cold


@pytest.mark.parametrize("work", [1, 1000])
def test_the_active_set_method_after_a_failed_large_region_solve_gets_as_much_work_again(monkeypatch, work):
    """When the large-region method's polish does not converge, the active-set method from the guess gets
    the work the interior point took (in factorisations), not its whole iteration budget: found on a
    refined face scan (103k vertices, a support of two thirds of the mesh), where both fail and the
    second ran for over half an hour. Here the large-region method is made to fail after ``work``
    factorisations: with 1 the active-set method stops short and says why; with 1000 it certifies,
    and the result counts both runs' work."""
    from dataclasses import replace
    from lqh.solvers import interior
    from lqh.solvers.settings import LocalSettings
    V, F = lqh.icosphere(4)
    calls = []

    def fails(prob, guess, *args, **kwargs):
        calls.append(len(guess))
        out = interior.LargeResult(np.zeros(0, dtype=np.int64), np.zeros(0))
        out.it, out.nfact = 0, work
        return out

    monkeypatch.setattr(interior, "solve_cold", fails)
    settings = LocalSettings(large_region=replace(interior.SETTINGS, min_guess=10))
    field = lqh.LocalizedField(V, F, solver="local", settings=settings)
    lam = lam_for_radius(field.E, 0, 1.0, 0.8)
    res = field.solve([0], [1.0], lam)
    assert calls and calls[0] >= 10
    ref = lqh.LocalizedField(V, F, solver="local").solve([0], [1.0], lam)
    assert ref.status == "solved" and ref.factorizations > 1       # more than one factorisation's work
    if work == 1:
        assert res.status == "solved_fallback"                      # the small mesh's OSQP fallback
        out = field.backend("local").solve(field.problem([0], [1.0], lam))
        assert out.status == "failed" and "with as much work again" in out.message   # no field to offer
        assert out.factorizations <= 3                              # 1 + 1 again, plus the step that exceeds it
    else:
        assert res.status == "solved" and res.objective == pytest.approx(ref.objective, rel=1e-12)
        assert res.factorizations >= work
