"""User-facing error types: each is printed as one line by the command lines, no traceback."""


class UserError(Exception):
    """Bad input: exit code 2, nothing written."""


class RunFault(Exception):
    """The run stopped on a fault of its environment (a checkpoint that cannot be written or
    read): exit code 3, the last complete checkpoint kept, the message says how to go on."""
