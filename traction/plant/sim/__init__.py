"""The simulated plant: its physics (:mod:`~traction.plant.sim.simulated`), its settings and
presets (:mod:`~traction.plant.sim.settings`), its compiled engine
(:mod:`~traction.plant.sim.compiled`, ``csrc/plant_step.c``) and the resection's bridge
(:mod:`~traction.plant.sim.bridge`)."""
