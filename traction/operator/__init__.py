"""The operator's side of a run, apart from any page that shows it: the actions (cut done, cut
off, pause, resume, abort, new targets) and how the loop carries them out
(:mod:`~traction.operator.controls`). The web console (:mod:`traction.console`) and the
resection's operators send them."""
