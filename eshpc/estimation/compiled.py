"""The compiled kernels of the estimator's hot paths, shared by its filters.

At 150 Hz the filters' arithmetic is tiny; what cost a flight was numpy's per-call overhead on
3-vectors and 3 x 3 matrices. The kernels of :mod:`~eshpc.estimation.ekf`,
:mod:`~eshpc.estimation.ukf` and :mod:`~eshpc.estimation.estimator` are the same formulas as the
numpy methods they replace (those stay, as the reference the tests hold the kernels to), written
once as CasADi expressions, compiled to C and cached (:func:`eshpc.model.codegen.compiled`), and
called through NumpyFunction. They agree with the numpy code to floating-point round-off
(summation order). This module holds the one way they are built and called,
:func:`estimator_kernel`; each filter's module holds its own expressions.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from eshpc.model.codegen import compiled_once
from eshpc.model.fastcall import NumpyFunction

if TYPE_CHECKING:
    from collections.abc import Callable

    import casadi as ca

__all__ = ["estimator_kernel"]


def estimator_kernel(key: tuple, build: Callable[[], ca.Function]) -> NumpyFunction:
    """A NumpyFunction (own buffers, so filters never share memory) of the compiled Function that
    ``build()`` makes; built and compiled once per process and ``key``
    (:func:`eshpc.model.codegen.compiled_once`)."""
    return NumpyFunction(compiled_once(("estimator",) + tuple(key), build)[0])
