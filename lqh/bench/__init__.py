"""``lqh bench``: the solver benchmark (:mod:`lqh.bench.solver`) and the drag benchmark (:mod:`lqh.bench.deform`)."""
