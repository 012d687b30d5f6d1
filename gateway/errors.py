"""One exception root for the whole project.

Every error a user can cause derives from :class:`DamperGatewayError`; the CLI turns
it into one ``error: …`` line and exit status 2. Subclasses also inherit the
matching built-in so that callers may catch either.
"""

from __future__ import annotations


class DamperGatewayError(Exception):
    """Root of every error raised on purpose by damper-gateway."""


class ParameterError(DamperGatewayError, ValueError):
    """A model parameter is missing, unknown or breaks its rule."""


class ConfigError(DamperGatewayError, ValueError):
    """A configuration or scenario file is malformed."""


class BusError(ConfigError):
    """The CAN bus cannot be opened, or none was chosen where one must be: python-can's or
    the operating system's error, with what to do about it."""


class DataError(DamperGatewayError, ValueError):
    """Input data (a CSV file, a frame) is malformed."""


class ObserverFileError(DamperGatewayError, ValueError):
    """An observer file is unreadable, of another format version, or inconsistent."""


class RecordingError(DamperGatewayError, ValueError):
    """A recording cannot be read, or cannot be written where asked."""


class DependencyError(DamperGatewayError, RuntimeError):
    """An optional library a command needs is not installed: its name and the install
    command (:func:`gateway.util.deps.require`)."""


class DesignError(DamperGatewayError, RuntimeError):
    """An observer synthesis failed or its result did not pass verification."""


class ExitStatus:
    """Exit statuses of ``damper-gateway`` (documented in the README) for scripts and CI."""

    OK = 0
    #: an unexpected failure (a bug: the traceback is printed)
    INTERNAL = 1
    #: bad input or usage: one ``error: …`` line names the file, row, key or flag
    BAD_INPUT = 2
    #: the command ran but its check failed (bus load over budget, replay mismatch, …)
    CHECK_FAILED = 3
    #: stopped by Ctrl-C (128 + SIGINT)
    INTERRUPTED = 130
    #: stopped by SIGTERM (128 + SIGTERM), outputs unwound as for Ctrl-C
    TERMINATED = 143
    #: the reader of standard output left (``… -o - | head``): quietly, as a Unix tool
    #: killed by SIGPIPE (128 + SIGPIPE)
    PIPE_CLOSED = 141
