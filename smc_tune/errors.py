"""User-facing errors: one clear message, exit code 2 at the command line.

The exceptions only; reading input files (and saying where in them a value is wrong) is :mod:`smc_tune.files`."""

from __future__ import annotations

__all__ = ["InputError", "BudgetExhausted", "Stagnated", "Interrupted"]


class InputError(ValueError):
    """Bad input from the user: a file, a field, a value.  Its message is shown as is."""


class BudgetExhausted(Exception):
    """Raised inside an optimizer when its evaluation budget is spent (caught by the search that set it)."""

    reason = "budget"


class Stagnated(BudgetExhausted):
    """Raised inside an optimizer when its best feasible value has stopped improving (the search's ``stall``
    test); its message is the stop reason."""

    @property
    def reason(self) -> str:
        """Why the search stopped: the message."""
        return str(self)


class Interrupted(InputError):
    """The user interrupted a long run (Ctrl-C, or SIGTERM); the message says what was kept."""


#: The signal that interrupted this process ("SIGINT" or "SIGTERM"), set by the command line's handler.
received_signal = "SIGINT"
#: Set by the command line's signal handlers: long loops check it, so that an interrupt that a library
#: swallowed (pycma catches everything in places) still ends the run at the next evaluation.
interrupted = False
