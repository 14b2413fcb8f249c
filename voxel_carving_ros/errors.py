"""The base of every error that bad input causes (a file, a parameter, a camera, a topic, a flag).

The CLI and the nodes print these in one line, naming the input; any other exception is a bug and
keeps its traceback. A ValueError for a wrong argument to a library function (shapes, dtypes) is a
programming error, not one of these.
"""


class InputError(ValueError):
    """Bad input; the message names it and says what was expected."""
