"""Errors that the command line reports as one line and exit code 2 (bad input or set-up)."""


class UsageError(ValueError):
    """Input or set-up that cannot be used; the message says what and where."""


class SetupError(UsageError):
    """The run could not start: no compiler for the FMU, an endpoint that cannot be used."""


class LogError(UsageError):
    """A log file that cannot be analysed; the message names the file and the problem."""


class RunError(RuntimeError):
    """The run started but could not go on (the command says why and exits with 1)."""
