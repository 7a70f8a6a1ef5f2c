"""The one error type of decomposition: the input cannot be turned into a plan, and why."""


class DecomposeError(ValueError):
    """The instruction (or the scene) cannot be decomposed; the message says why in one line."""
