"""Independent checks of the model and of the paper's inequalities.

Nothing in the package outside this subpackage imports it at run time: it is kept
independent so that checking the model against it means something (a test enforces this).

* :mod:`~eshpc.verify.lagrangian` - the taut system as a constrained Lagrangian DAE (numpy).
* :mod:`~eshpc.verify.model_checks` - the model against that DAE, impacts, energy.
* :mod:`~eshpc.verify.lyapunov_bounds` - Section IV's bounds sampled over their domain.
"""
