"""Automatic traction-assisted resection: the paper's Algorithm 1 as a state machine.

States and their transitions (every one is an event in the run log, source ``resection``):

    approach --F_p < touch--> grasp --F_g >= F_g*--> pull(0) --F_p >= F_p*(i) or a distance
    limit--> hold(i) --cut made--> [F_p >= cutoff] pull(i+1) with F_p*(i+1) = rho F_p*(i)
                                   [F_p <  cutoff, or F_p*(i+1) < cutoff]
                                         check --cut off--> move_out --> done
                                                         --not yet--> hold (another cut)

* **approach**: move forward (lower driver at ``-approach_mm_s``) while F_p >= F_p^t.
* **grasp**: Mode I (the controller's ``grasp`` mode) until F_g reaches F_g*.
* **pull(i)**: the strategy's pull mode toward (F_g*, F_p*(i)) until F_p reaches F_p*(i), or
  the pull since this phase began reaches ``dp_inc_max_mm``, or since the first pull
  ``dp_tot_max_mm`` (then it holds and says which limit stopped it).
* **hold(i)**: hold still for the cut (the strategy's hold mode: both drivers still, or F_g
  kept by Mode I with the lower driver compensating). The operator reports the cut.
* **check**: F_p fell below the cutoff (or the next target would be below it: ours, so that
  a biased F_p estimate cannot keep the loop going on air): the operator says whether the
  piece is off; if not, one more cut (at most ``max_extra_cuts``), then ``failed``.
* **move_out**: the grasp kept, pull back ``move_out_mm`` at ``move_out_mm_s``; then done.

"Reaches" means within ``reach_tol`` (relative) of the target. The strategy (see
:data:`STRATEGIES`) picks the controller's modes in pull and hold; ``distance`` pulls a fixed
``distance_per_cut_mm`` per cut with no F_p control (the paper's first variant).

The machine is itself a :class:`~traction.control.base.Controller` wrapping the strategy's
controller: it sets that controller's mode (through a :class:`LiveSchedule`) and targets
(through a :class:`LiveReference`), and overrides the drivers where the algorithm moves by
distance. The operator is a hook: :class:`SimulatedOperator` answers from the truth and makes
the plant's cuts; :class:`TerminalOperator` asks a person, without blocking the loop.
"""

from __future__ import annotations

from traction.operator.resection import SimulatedOperator, TerminalOperator
from traction.resection.machine import LiveReference, LiveSchedule, Operator, Resection, build
from traction.resection.settings import STATES, STRATEGIES, ResectionSettings, Strategy

__all__ = [
    "STATES",
    "STRATEGIES",
    "LiveReference",
    "LiveSchedule",
    "Operator",
    "Resection",
    "ResectionSettings",
    "SimulatedOperator",
    "Strategy",
    "TerminalOperator",
    "build",
]
