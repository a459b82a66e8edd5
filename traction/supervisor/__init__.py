"""The safety supervisor between the controller and the plant, for every controller and plant.

Each control period it checks the inputs (measurement, estimate, the controller's output and
compute time) and shapes the command. Every condition is an event in the run log when it
starts (with its cause and the reaction) and when it clears. Reactions, in priority order:

- **stop** (latched for the run): the controller raised ``latch_after`` times in a row; the
  grasp was lost (F_p collapsed while pulling, or a pull met no force); the sensors disagree
  (the cable relation between camera, upper encoder and gauge moved); the device's clock or
  sequence went backwards (it restarted); the drivers execute a command this host did not
  send; a driver is at its travel end. These need the operator. The drivers decelerate to
  zero within the move limits.
- **release** (F_g above F_g_max, or the spring beyond its sensing range): open the jaws
  slowly (u2 = -release speed) with the pull held (u1 = 0): F_g and F_s are raised only by
  the cable, so slackening it lowers them directly, and slowly so the tissue is not dropped.
  (Holding still would keep the spring where it is: out of range for good.)
- **back off** (F_p above F_p_max): ease the pull (u1 = -back-off speed) with the grasp held
  (u2 = 0): moving the instrument towards the tissue lowers F_p without loosening the grip.
- **hold still** (the forces cannot be trusted or the controller failed): a NaN or
  out-of-range sensor value, a saturated gauge, a stale or frozen camera, camera frames out
  of order (an id below the last), a gauge stuck or
  noisy beyond ``gauge_noise_N``, no fresh sensor frame (stale data), a spring force below
  its sensing range, a sudden force jump, the controller raising or returning
  garbage, or ``overrun_latch`` deadline overruns in a row: decelerate to zero within the
  move limits and wait until the cause has been gone for ``clear_s``. Moving on bad data is
  the danger; standing still is safe for the tissue.
- otherwise the controller's command, **scaled** (both drivers by one factor, so the
  direction is kept) to the speed limits, then by the **force filter** (so the forces
  predicted at the drivers' stop stay inside the limits), with each driver's change limited
  to its move limit and a driver stopped before its travel end. Every reaction obeys the same
  speed, move and travel limits.

A measurement whose device time is implausible (more than ``time_jump_s`` ahead) is refused
by :meth:`Supervisor.admit` before the estimator or the controller sees it (a hold).

:class:`Supervisor` is the readable reference; :func:`make_supervisor` (what the rig uses)
gives the compiled twin of its per-cycle work where a C compiler is
(:mod:`traction.supervisor.compiled`: the same commands and events, several times faster).
"""

from traction.supervisor.compiled import make_supervisor
from traction.supervisor.core import NOT_ADMITTED, Supervisor
from traction.supervisor.sanitize import sanitize_estimate, sanitize_measurement
from traction.supervisor.settings import (
    CONDITIONS,
    INF,
    MODE_CODES,
    PRIORITY,
    REACTIONS,
    SupervisorSettings,
    _cable_compliance,
)

__all__ = [
    "CONDITIONS",
    "INF",
    "MODE_CODES",
    "NOT_ADMITTED",
    "PRIORITY",
    "REACTIONS",
    "Supervisor",
    "make_supervisor",
    "SupervisorSettings",
    "_cable_compliance",
    "sanitize_estimate",
    "sanitize_measurement",
]
