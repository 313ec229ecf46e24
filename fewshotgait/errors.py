"""Errors that mean "the input is wrong", as opposed to bugs.

The CLI turns every FewShotGaitError into one line on stderr and exit status 2, without a
traceback; anything else is a bug and keeps its traceback.
"""


class FewShotGaitError(Exception):
    """Bad input from the user: the message is one line naming what is wrong and where."""


class DataError(FewShotGaitError):
    """A recording directory (or a simulated dataset) that breaks the data contract."""


class ConfigError(FewShotGaitError):
    """A suite file, a --set override or a command-line option that is not acceptable."""


def one_line(exc: BaseException, limit: int = 500) -> str:
    """An exception's message on one line (whitespace runs collapsed), at most `limit` characters:
    what records, error lines and broken-plugin notes show."""
    return " ".join(str(exc).split())[:limit]


def describe(exc: BaseException, limit: int = 500) -> str:
    """`one_line` led by the exception's type, for errors whose type says something (a method's)."""
    return f"{type(exc).__name__}: {one_line(exc, limit)}"[:limit]
