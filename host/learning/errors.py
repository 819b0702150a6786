"""The one error type of the learning package.

Everything a user can fix (a bad file, a field with NaN, too little data) is a
`DataError` whose message names the file or field and says what to do; the CLI
turns it into a one-line message instead of a traceback.
"""


class DataError(ValueError):
    """Input that cannot be learned from as given; the message says how to fix it."""
