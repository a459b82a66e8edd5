"""The composition root: one :class:`RigSpec` -> one assembled run (:class:`Rig`).

Every closed-loop run in traction is put together here, and only here: ``traction simulate``
and ``traction run``, every study (the fault campaign and the resection included), the
benchmarks and the tests. A spec names the plant (settings, a preset, or a plant already
opened, e.g. a serial device), the controller and its estimator, the supervisor's settings,
the reference, and optionally the resection (Algorithm 1 drives the run).

The limits and the period have one owner. The plant's settings give the control period and
the drivers' limits (:func:`limits`); on a device its HELLO does, each value capped by the
configured one (a device can narrow a limit, never widen it). The supervisor enforces those
limits; the MPC plans inside them (:func:`traction.registry.mpc_overrides`: its input, move
and force limits are the supervisor's, a configured one may only be tighter); a generated MPC
library built for other force limits is refused when it loads (:mod:`traction.mpc.codegen`);
a controller or plant with another period is a :class:`~traction.settings.SettingsError`
naming both values.
"""

from traction.run.assemble import Rig, assemble, limits, open_plant, simulate
from traction.run.spec import MAX_DURATION_S, RESECTION_MAX_S, RigSpec

__all__ = [
    "MAX_DURATION_S",
    "RESECTION_MAX_S",
    "Rig",
    "RigSpec",
    "assemble",
    "limits",
    "open_plant",
    "simulate",
]
