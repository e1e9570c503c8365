"""Call a CasADi Function on numpy arrays without building DM objects.

An ordinary ``f(x, u)`` call converts every argument to a DM and every result back, which
costs several times the evaluation of a 22-state model. ``Function.buffer()`` binds numpy
memory to the inputs and outputs once; a call then copies the arguments in and triggers
the evaluation. The plant makes one such call per control period (its fused steps), the
estimator a few per step.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["NumpyFunction"]


class NumpyFunction:
    """``NumpyFunction(f)(*args)`` evaluates ``f`` with dense numpy inputs and returns a
    fresh 1-D array per output (a single array if ``f`` has one output). Inputs are
    flattened column-major, as CasADi stores them."""

    def __init__(self, f: ca.Function):
        self.f = f
        self._in = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._out = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i in range(f.n_in()):
            if f.nnz_in(i) != f.numel_in(i):
                raise ValueError(f"{f.name()}: input {i} is sparse; NumpyFunction needs dense inputs")
        for i in range(f.n_out()):
            if f.nnz_out(i) != f.numel_out(i):
                raise ValueError(f"{f.name()}: output {i} is sparse; densify it first")
        self._buf, self._trigger = f.buffer()
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __deepcopy__(self, memo):
        # a copy of an object that holds this (a branched flight's plant or estimator) shares
        # it: the buffers are scratch, refilled by every call, and the copies run one after
        # the other in a process, never at the same time
        return self

    def __call__(self, *args: ArrayLike) -> np.ndarray | tuple[np.ndarray, ...]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.f.name()} takes {len(self._in)} arguments, got {len(args)}")
        for dst, a in zip(self._in, args):
            if isinstance(a, (float, int)) or (isinstance(a, np.ndarray) and a.ndim == 1):
                dst[:] = a  # already flat (the common case): no ravel
            else:
                dst[:] = np.ravel(a, order="F")
        self._trigger()
        if len(self._out) == 1:
            return self._out[0].copy()
        return tuple(o.copy() for o in self._out)
