"""The operator's side of a run, apart from any page that shows it:

- :mod:`~traction.operator.controls`: the actions (cut done, cut off, pause, resume, abort,
  new targets) and how the loop carries them out;
- :mod:`~traction.operator.resection`: the operators Algorithm 1 asks (the simulated surgeon,
  a person at the terminal);
- :mod:`~traction.operator.terminal`: one terminal status line the prompts do not collide with.

The web console (:mod:`traction.console`) and the resection's operators send the actions."""
