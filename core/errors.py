"""The error types of Slice Rig: every message says what is wrong and what to do."""


class SliceRigError(ValueError):
    """Bad input or an impossible request; the message is meant for the user."""


class Cancelled(SliceRigError):
    """The user cancelled a long computation; nothing was changed."""

    def __init__(self, message: str = "Cancelled by the user; nothing was changed."):
        super().__init__(message)
