"""One exception type for every problem a user can fix: the CLI prints it as one line, exit 2."""


class MnsliceError(Exception):
    """A user-facing error; ``str(err)`` is the one-line message."""


class ConfigError(MnsliceError):
    """Invalid configuration file or option."""


class MeshError(MnsliceError):
    """A mesh that cannot be loaded, repaired or placed."""


class PlanError(MnsliceError):
    """A part that this head or machine cannot print."""


class GcodeError(MnsliceError):
    """A malformed program; carries the 1-based line number."""

    def __init__(self, message: str, line: int | None = None):
        self.line = line
        super().__init__(f"line {line}: {message}" if line is not None else message)
