"""A finished run as data: :class:`Result` with its files, result.h5 (:mod:`.hdf5`: units,
axes, scales) and metrics.json, read back by :func:`load_result`."""

from safehull.results.result import (
    METRICS_FILE,
    RESULT_FILE,
    Result,
    ResultFileError,
    load_result,
)

__all__ = ["METRICS_FILE", "RESULT_FILE", "Result", "ResultFileError", "load_result"]
