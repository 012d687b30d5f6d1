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


class DataError(DamperGatewayError, ValueError):
    """Input data (a CSV file, a frame) is malformed."""


class ObserverFileError(DamperGatewayError, ValueError):
    """An observer file is unreadable, of another format version, or inconsistent."""


class DesignError(DamperGatewayError, RuntimeError):
    """An observer synthesis failed or its result did not pass verification."""
