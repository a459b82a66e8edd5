"""The optional extras (``[project.optional-dependencies]`` in pyproject.toml) and the one way
every message names their install.

traction is installed from its source folder (``pip install .``), so an extra is
``pip install '.[NAME]'`` there; ``traction[NAME]`` would ask PyPI for a package of that name,
which is not this one.
"""

from __future__ import annotations

#: each extra and what needs it
EXTRAS = {
    "console": "the operator's console (--console): aiohttp, and Plotly's JavaScript",
    "export": "traction export (Parquet, MCAP) and RunLog.to_pandas(): pyarrow, mcap, pandas",
    "dask": "studies on a Dask cluster (--scheduler): dask.distributed",
}


def install_hint(extra: str) -> str:
    """``pip install '.[extra]' (in traction's source folder)``; an unknown extra is a
    ValueError (a hint must name one that exists)."""
    if extra not in EXTRAS:
        raise ValueError(f"no extra {extra!r}; the extras are {sorted(EXTRAS)}")
    return f"pip install '.[{extra}]' (in traction's source folder)"
