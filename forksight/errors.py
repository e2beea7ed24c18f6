"""One error type for bad user input: the CLI turns it into one stderr line and exit 2."""


class InputError(ValueError):
    """Malformed or inconsistent input (file, field, value). The message names the culprit."""
