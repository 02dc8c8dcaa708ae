"""Typed errors shared by every layer (the lowest module of the package).

:class:`InputError` is how the solver and the constraints say that the input is wrong:
it carries the request field it concerns, so the HTTP layer answers 422 naming that
field and the CLI exits with status 2, without reading the message text.
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: ``field`` names the request field (``"contacts.max_forces"``,
    ``"centerline.points"``), ``problem`` says what is wrong with it.

    ``str(error)`` is ``"field: problem"``. A subclass of ``ValueError`` so that code
    catching ``ValueError`` keeps working.
    """

    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem

    def __reduce__(self):  # picklable across process pools with both arguments
        return (type(self), (self.field, self.problem))


class LimitExceeded(InputError):
    """A size above a deployment limit: ``count`` ``noun`` against ``limit``, set by the
    setting ``setting`` (a :class:`rodforce.solver.problem.Problem` field name)."""

    def __init__(self, field: str, count: int, noun: str, limit: int, setting: str,
                 hint: str = ""):
        super().__init__(field, f"{count} {noun} exceed the limit of {limit}"
                                + (f"; {hint}" if hint else ""))
        self.count, self.noun, self.limit, self.setting, self.hint = (
            count, noun, limit, setting, hint)

    def __reduce__(self):
        return (type(self), (self.field, self.count, self.noun, self.limit, self.setting,
                             self.hint))


SOLVE_FAILURES: tuple[type[Exception], ...] = (ArithmeticError, RuntimeError, ValueError)
"""What a solve raises when the frame's numerical problem could not be solved (every
backend failed, non-finite numbers): the frame's own failure, answered as a 422 naming
``solver``, not a bug. Anything else from a solve is a bug (a 500, logged)."""
