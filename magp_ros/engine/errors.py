"""Typed errors of the engine: callers act on the view at fault, not on message text."""
from __future__ import annotations



class InputError(ValueError):
    """Inputs the Reconstructor refuses. `view`: the index of the view at fault, or None when
    the problem is not one view's (an empty list, a wrong count)."""

    def __init__(self, message, view=None):
        super().__init__(message)
        self.view = view
