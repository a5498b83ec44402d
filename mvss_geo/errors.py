"""Exception hierarchy. Library code raises these; only the CLIs turn them into exit codes."""


class MvssError(Exception):
    """Base class of every error raised on purpose by mvss-geo."""


class DataError(MvssError):
    """Input data is missing, unreadable or inconsistent. The message names the file and the problem."""


class TrajectoryError(DataError):
    """A trajectory file or array is malformed, or two trajectories cannot be associated."""


class ConfigError(MvssError):
    """An option, configuration or checkpoint does not fit what was asked for."""


class TrackingError(MvssError):
    """A pose source could not produce any usable pose (e.g. the first frame has no valid depth)."""
