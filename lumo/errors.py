"""The typed errors lumo raises for bad input.

Every error names what was wrong: the file, the field and the value, so that a user
reads one line and knows what to change. Numerical outcomes of a fit (did not
converge, non-finite residuals) are never exceptions: they are the fit's status.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class LumoError(Exception):
    """Base class of every error lumo raises on purpose."""


class BackendError(LumoError):
    """The Mitsuba variant or the LLVM/CUDA backend behind it cannot be used."""


class SpecError(LumoError, ValueError):
    """A fit definition (TOML file or Python arguments) is invalid.

    Arguments:
        message: what is wrong.
        file: the file the value came from, if any.
        field: the dotted name of the field (`parameters.n.bounds`), if any.
    """

    def __init__(self, message: str, *, file: object = None, field: str | None = None):
        self.file = None if file is None else str(file)
        self.field = field
        where = ", ".join(x for x in (self.file, field and f"field '{field}'") if x)
        super().__init__(f"{where}: {message}" if where else message)


class SceneError(SpecError):
    """A scene cannot be loaded, or lacks what a fit refers to."""


class ImageError(SpecError):
    """An image file is missing, unreadable, non-finite or of the wrong shape."""


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """A ' (did you mean ...?)' suffix naming the closest of `choices`, or ''."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.5)
    return f" (did you mean '{close[0]}'?)" if close else ""
