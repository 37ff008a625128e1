"""One exception hierarchy for legmocap.

The command line turns any :class:`LegmocapError` into a one-line message and exit code 1;
anything else is a bug and keeps its traceback.
"""


class LegmocapError(Exception):
    """Base of every error legmocap raises on purpose (bad input, impossible request)."""


class ConfigError(LegmocapError):
    """A configuration file or value is invalid (the message names the key)."""


class FormatError(LegmocapError):
    """A file is missing, unreadable or not laid out as its format requires."""


class ModelBuildError(LegmocapError):
    """The articulated model cannot be built from the given scan and landmarks."""


class SimulationError(LegmocapError):
    """The simulator was asked for something it cannot make."""


class CaptureError(LegmocapError):
    """A depth source (sensor, replay, simulator) failed or was misused."""


class TrackingError(LegmocapError):
    """Tracking cannot start or continue (not per-frame non-convergence, which is data)."""


class ExportError(LegmocapError):
    """An export cannot be written."""


class AnalysisError(LegmocapError):
    """A comparison or report cannot be made (e.g. no common time span with the reference)."""
