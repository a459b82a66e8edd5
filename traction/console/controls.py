"""Deprecated: moved to :mod:`traction.operator.controls` (issue 28); this path is that module
itself, with a ``DeprecationWarning``, until the next release."""

import sys
import warnings

import traction.operator.controls as _moved

warnings.warn(
    "traction.console.controls moved to traction.operator.controls; the old name works until "
    "the next release",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = _moved
