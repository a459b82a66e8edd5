"""The suite's shared settings.

``MPCSettings.solver = "auto"`` (the default) builds the generated C step for each set of
compile-time settings, about 2 s each; the suite varies them in some 45 ways, so it keeps
"auto" on osqp (the tests written against its answers, counts and faults). The generated
step has tests of its own (``tests/mpc/test_codegen.py``, and the ones that clear this).
"""

import os

os.environ["TRACTION_MPC_SOLVER"] = "osqp"
