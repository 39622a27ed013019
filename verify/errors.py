"""Bad input: one exception type, one line of output, exit code 2."""

from __future__ import annotations

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

COMMAND_LINE = "command line"  # the <file> of an error in the arguments themselves


class InputError(Exception):
    """Something a user gave us is wrong. ``where`` is a file path or ``COMMAND_LINE``."""

    def __init__(self, where, field: str, message: str):
        super().__init__(f"{where}: {field}: {message}")
        self.where, self.field, self.message = str(where), field, message

    def line(self) -> str:
        return f"sailverify: error: {self.where}: {self.field}: {self.message}"


class Stopped(Exception):
    """A signal asked a run to stop; ``code`` is the shell's exit status for it."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code, self.message = code, message
