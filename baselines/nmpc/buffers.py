"""Zero-copy evaluation of CasADi Functions on numpy arrays (the NMPC hot path)."""

from __future__ import annotations

import casadi as ca
import numpy as np


class BufferedFunction:
    """A CasADi Function evaluated through its ``FunctionBuffer``: inputs and outputs are numpy arrays held here.

    Args:
        fun: the Function.
        inputs: arrays to use for some inputs (shared, e.g. the outputs of another function); the others are
            zero arrays of the input's size, owned here. Write the inputs in place, then call.
    """

    def __init__(self, fun: ca.Function, inputs: dict[str, np.ndarray] | None = None):
        self.fun = fun
        self.names_in = fun.name_in()
        self.names_out = fun.name_out()
        self.ins = dict(inputs or {})
        for i, name in enumerate(self.names_in):
            if name not in self.ins:
                self.ins[name] = np.zeros(fun.nnz_in(i))
        self.outs = {name: np.zeros(fun.nnz_out(i)) for i, name in enumerate(self.names_out)}
        for array in (*self.ins.values(), *self.outs.values()):
            if not (array.dtype == np.float64 and array.flags.c_contiguous):
                raise ValueError("BufferedFunction arrays must be contiguous float64")
        self._buffer, _ = fun.buffer()
        # bound once: the arrays are only ever written in place (``array[:] = ...``), never replaced
        self._views = [memoryview(self.ins[name]) for name in self.names_in], \
            [memoryview(self.outs[name]) for name in self.names_out]
        for i, view in enumerate(self._views[0]):
            self._buffer.set_arg(i, view)
        for i, view in enumerate(self._views[1]):
            self._buffer.set_res(i, view)

    def __call__(self) -> dict[str, np.ndarray]:
        """Evaluate on ``self.ins``; the results are in (and returned as) ``self.outs``."""
        self._buffer._eval()
        return self.outs

    def stats(self) -> dict:
        """The solver statistics of the last call (conic / nlpsol Functions)."""
        return self._buffer.stats()
