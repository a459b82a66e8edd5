"""Test-only code (issue 28): the recorder of a Python MPC's QPs in a closed loop, which the
generated step's tests (tests/mpc/test_codegen.py) and benchmarks/solvers.py replay."""

from __future__ import annotations

import numpy as np

from traction.control.base import Wrapper


class QPRecorder(Wrapper):
    """Wraps a Python MPC in the loop and keeps, per step, its QP inputs (``last_qp``: what
    :meth:`GeneratedStep.set_recorded` replays), the command and the status. A step that
    built no QP (an unhealthy estimate) is kept without inputs."""

    def __init__(self, mpc) -> None:
        super().__init__(mpc)
        self.steps: list[dict] = []

    def __call__(self, t, est, ref):
        self.inner.last_qp = None
        cmd = self.inner(t, est, ref)
        q = dict(self.inner.last_qp or {})
        q.update(u=np.array([cmd.u1_mm_s, cmd.u2_mm_s]), status=self.inner.status)
        self.steps.append(q)
        return cmd
