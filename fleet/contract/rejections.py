"""Counting and logging the inputs a process drops, for its status.

Every role has one :class:`Rejections`: a message that fails validation (schema, operating
area) or makes its handler raise is logged once, with the key it came on and why, counted, and
dropped; the count and the latest reason go out in the role's status message
(``rejected_inputs``, ``last_rejection``), so a test or an operator sees what was refused.
"""

from __future__ import annotations

import logging
import threading

from pydantic import ValidationError

MAX_REASON_CHARS = 512


def validation_reason(error: ValidationError) -> str:
    """The first problem of a pydantic error as ``field: why`` (no URLs, no input dump)."""
    problems = error.errors(include_url=False, include_input=False)
    if not problems:
        return "invalid message"
    first = problems[0]
    where = ".".join(str(part) for part in first["loc"]) or "message"
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return f"{where}: {first['msg']}{more}"


class Rejections:
    """A thread-safe count of dropped inputs, with the latest reason."""

    def __init__(self, logger: logging.Logger) -> None:
        self._log = logger
        self._lock = threading.Lock()
        self.count = 0
        self.last = ""

    def reject(self, sender: str, what: str, reason: str) -> None:
        """Log (once, here) and count one dropped input from key ``sender``."""
        text = f"{what} from {sender}: {reason}"[:MAX_REASON_CHARS]
        with self._lock:
            self.count += 1
            self.last = text
        self._log.warning("rejected %s", text)

    def failed(self, sender: str, what: str, error: BaseException) -> None:
        """An unexpected exception while handling an input: logged with its traceback,
        counted as a rejection (the process keeps serving)."""
        text = f"{what} from {sender}: internal error {type(error).__name__}: {error}"
        with self._lock:
            self.count += 1
            self.last = text[:MAX_REASON_CHARS]
        self._log.error("rejected %s", text, exc_info=error)
