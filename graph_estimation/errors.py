"""The package's exception hierarchy.

Every error the package raises on purpose derives from :class:`GraphEstimationError`, so a
caller (and the command line) can tell a bad input from a bug. Messages name the stream,
the field, the sample index and what was expected.
"""


class GraphEstimationError(Exception):
    """Base class of every error this package raises deliberately."""


class InvalidLog(GraphEstimationError):
    """A sensor log (in memory or on disk) that cannot be used as it is."""

    def __init__(
        self,
        message: str,
        *,
        stream: str | None = None,
        field: str | None = None,
        index: int | None = None,
    ) -> None:
        where = []
        if stream is not None:
            where.append(f"stream '{stream}'")
        if field is not None:
            where.append(f"field '{field}'")
        if index is not None:
            where.append(f"sample {index}")
        prefix = ", ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)
        self.stream = stream
        self.field = field
        self.index = index


class InvalidParameter(GraphEstimationError):
    """A parameter value (configuration file or argument) outside its valid range."""


class RobotModelError(GraphEstimationError):
    """A robot model that cannot be loaded, or a frame or joint it does not have."""


class StaleMeasurement(GraphEstimationError):
    """A measurement older than what an online estimator can still use (e.g. outside the lag)."""


class EstimatorFailure(GraphEstimationError):
    """An estimator that could not go on (e.g. a peer's solver met an indeterminate system)."""
