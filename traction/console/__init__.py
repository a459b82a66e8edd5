"""The operator's console and controls.

- :mod:`~traction.operator.controls`: the actions (cut done, cut off, pause, resume, abort,
  new targets), their queue and :class:`Operated`, which carries them out in the loop;
- :mod:`~traction.console.feed`: the loop's rows handed to the console (decimated);
- :mod:`~traction.console.server`: the local web page (aiohttp, Plotly from its Python
  package), live over a WebSocket, with a control token;
- :mod:`~traction.console.session`: a console for an assembled rig;
- :mod:`~traction.operator.terminal`: one status line the prompts do not collide with.

The server's libraries are the optional extra ``console`` (:mod:`traction.extras`) and load
only when a console starts.
"""

from traction.console.feed import LIVE_COLUMNS, Feed
from traction.operator.controls import (
    ACTIONS,
    Action,
    ActionOperator,
    Controls,
    Operated,
    OperatorSettings,
    SteeredReference,
)

__all__ = [
    "ACTIONS",
    "LIVE_COLUMNS",
    "Action",
    "ActionOperator",
    "Controls",
    "Feed",
    "Operated",
    "OperatorSettings",
    "SteeredReference",
]
