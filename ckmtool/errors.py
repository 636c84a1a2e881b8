"""The error classes of the library/CLI boundary.

The command line (``stages/common.report_errors``) turns a :class:`UserError` into one
``error: ...`` line and exit code 2; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user (parameters, names, artifacts): one error line, exit 2."""
