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
        self._buffer, _ = fun.buffer()

    def __call__(self) -> dict[str, np.ndarray]:
        """Evaluate on ``self.ins``; the results are in (and returned as) ``self.outs``."""
        buf = self._buffer
        # (re)bind the buffers each call: CasADi's FunctionBuffer does not always see in-place updates
        for i, name in enumerate(self.names_in):
            buf.set_arg(i, memoryview(self.ins[name]))
        for i, name in enumerate(self.names_out):
            buf.set_res(i, memoryview(self.outs[name]))
        buf._eval()
        return self.outs

    def stats(self) -> dict:
        """The solver statistics of the last call (conic / nlpsol Functions)."""
        return self._buffer.stats()
