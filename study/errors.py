"""The one exception type that the command line turns into a one-line message."""


class StudyError(ValueError):
    """Bad input from the user: a model file, a gain, a variant, a setting.

    The message is one line that says what is wrong and how to fix it; the
    command line prints it on standard error and exits with status 2.
    """
