"""One exception hierarchy: every error the library raises on purpose is an ``NNVerifyError``.

Messages are written for the person at the keyboard: they name the file, the node, the property or
the field, and say what was expected. The CLI prints ``str(error)`` on one line and exits with code 2.
"""


class NNVerifyError(Exception):
    """Base class of every error nnverify raises on purpose."""


class ModelError(NNVerifyError):
    """A model file or module that cannot be loaded: missing, malformed, or an unsupported operator."""


class PropertyError(NNVerifyError):
    """A property file or value that is malformed or does not fit the model."""


class OptionsError(NNVerifyError):
    """An option out of its range (a negative timeout, an unknown method …)."""
