"""Keeping C libraries' chatter off stdout (PyBullet prints on connect, V-HACD its progress)."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def silenced_stdout():
    """Send file descriptor 1 to /dev/null for the duration (C-level writes included)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
