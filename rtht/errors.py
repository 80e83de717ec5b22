"""The root of rtht's errors: one class every failure meant for the operator derives from.

An :class:`RthtError`'s message is one line that says what is wrong and where (a file and a
field, a socket, a process); the CLI prints it as ``rtht: error: ...`` and exits 2, in one
place (:func:`rtht.cli.main`). Anything else that escapes is a bug and keeps its traceback.

Standard library only and no imports at all, so every module may derive from it: the client
path (an e-stop), and ``hal`` (a backend's :class:`hal.base.HalError`), which imports nothing
else of rtht. The subclasses live beside the code that raises them; each keeps the other bases
code catches it by (a ``ReplayError`` is a ``ValueError``, a ``SweepError`` a ``ConfigError``).
"""

from __future__ import annotations


class RthtError(Exception):
    """A failure the operator can act on; the message is one line."""
