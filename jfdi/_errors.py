class JfdiInputError(ValueError):
    """Bad user input (model file, study file, CLI arguments).

    The message is one line naming the file, the element or field and the problem; the CLI
    prints it and exits with status 2.
    """


class ModelError(JfdiInputError):
    """A model file or bond graph that cannot be turned into a port-Hamiltonian model."""


class CausalityError(ModelError):
    """The bond graph needs derivative causality or has an algebraic loop."""
