"""Exceptions a user can act on. The CLI turns each into a one-line message and exit status 2."""


class CanestError(Exception):
    """Base of errors caused by input (files, configs, arguments), not by a bug."""


class InputError(CanestError):
    """A recording, DBC or argument that canest cannot use; the message says where and why."""
