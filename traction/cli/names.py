"""The names the command line offers, as plain tuples: parsing ``traction ...`` (and its
``--help``) imports no model, study or plotting code. Each is the registry's own list, which
``tests/test_cli_errors.py`` checks against the registries themselves."""

#: traction.plant.sim.settings.PRESETS
PRESETS = ("bench", "bench_ideal", "chicken", "beef")
#: traction.reference.PROFILES
PROFILES = ("traction", "step-grasp", "step-pull")
#: traction.studies.STUDIES (the per-controller studies), then the studies run once for all
STUDIES = (
    "step",
    "grasp",
    "pull",
    "traction",
    "mismatch",
    "estimation",
    "identification",
    "faults",
)
ONCE_STUDIES = ("resection", "robustness", "calibration")
#: traction.studies.compare.DEFAULT_CONTROLLERS
DEFAULT_CONTROLLERS = ("pid+paper", "pid+observer", "mpc+observer", "mpc-adaptive+observer")
#: traction.resection.STRATEGIES
STRATEGIES = ("distance", "pid-locked", "pid-decoupled", "mpc", "mpc-adaptive")
