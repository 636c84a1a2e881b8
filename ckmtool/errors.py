"""Error types of ckmtool: user errors (bad input) versus bugs."""


class UserError(ValueError):
    """Bad input from the user (a parameter, a file, an option): the CLI prints one ``error:`` line and exits 2."""
