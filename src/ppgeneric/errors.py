"""One root exception and specific subclasses that carry context.

Every subclass also derives from the matching built-in (``ValueError``,
``RuntimeError``) so that callers that do not know ppgeneric can still catch
them sensibly.
"""

from __future__ import annotations


class PPGenericError(Exception):
    """Root of every error raised by ppgeneric."""


class URDFError(PPGenericError, ValueError):
    """A URDF that cannot be used: not a URDF, malformed, no actuated joint."""


class FloatingBaseError(PPGenericError, ValueError):
    """A robot with a floating base: out of scope for ppgeneric (fixed-base arms only)."""


class JointNotFound(PPGenericError, KeyError):
    """A joint name that the robot does not have; lists the valid names."""

    def __init__(self, name: str, valid: list[str], what: str = "joint") -> None:
        self.name = name
        self.valid = list(valid)
        super().__init__(f"unknown {what} {name!r}; the robot's {what}s are: {', '.join(self.valid)}")

    def __str__(self) -> str:  # KeyError quotes its argument; keep the message readable
        return str(self.args[0])


class InvalidInertia(PPGenericError, ValueError):
    """A (perturbed) link inertia that is not physically valid."""


class ScenarioError(PPGenericError, ValueError):
    """A scenario file or object that does not validate; names the key and the problem."""


class VisualizerError(PPGenericError, RuntimeError):
    """The meshcat visualiser could not start or connect."""
