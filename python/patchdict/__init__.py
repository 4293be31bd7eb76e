"""patchdict: learn a dictionary of local surface shapes from huge LAS/LAZ/PLY scans.

The library's stages as plain functions, for any task runner (Ray, Spark, Dask, a
process pool): each takes paths and the stage's parameters as keyword arguments, named as
in a ``[[run]]`` table of a ``patchdict run`` config, releases the GIL while it works and
returns the stage's summary as a dict (what the command line's ``--json`` prints).

- :func:`run`: the whole chain of a TOML config (``patchdict run``).
- :func:`tile`, :func:`patches`, :func:`train`, :func:`encode`, :func:`report`: one stage
  each, writing its folder as the command of the same name does, to the same bytes.
- :func:`info`: what a scan's header says.
- :func:`read_points`: a scan's points as ``pyarrow.RecordBatch`` chunks (zero-copy, via
  the Arrow C data interface).
- :func:`omp_encode`: Batch-OMP sparse codes of NumPy signals against a dictionary.

Errors are :class:`PatchdictError` subclasses by kind (:mod:`patchdict.errors`), with the
library's message, which names the file. Nothing here imports Dask.
"""

from ._native import (
    PointReader,
    __version__,
    encode,
    info,
    omp_encode,
    patches,
    read_points,
    report,
    run,
    tile,
    train,
)
from .errors import (
    BusyError,
    InputError,
    InternalError,
    IoError,
    MismatchError,
    ParamError,
    ParquetError,
    PatchdictError,
    PatchdictWarning,
    TruncatedError,
    UsageError,
)

__all__ = [
    "BusyError",
    "InputError",
    "InternalError",
    "IoError",
    "MismatchError",
    "ParamError",
    "ParquetError",
    "PatchdictError",
    "PatchdictWarning",
    "PointReader",
    "TruncatedError",
    "UsageError",
    "__version__",
    "encode",
    "info",
    "omp_encode",
    "patches",
    "read_points",
    "report",
    "run",
    "tile",
    "train",
]
