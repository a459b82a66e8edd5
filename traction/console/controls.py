"""Deprecated: moved to :mod:`traction.operator.controls` (issue 28); this path is that module
itself, with a ``DeprecationWarning``, until the next release."""

import sys

import traction.operator.controls as _moved
from traction.deprecation import warn_moved

warn_moved(__name__, _moved.__name__)
sys.modules[__name__] = _moved
