"""Import PyBullet without its build banner.

PyBullet's C module prints ``pybullet build time: ...`` when it is loaded (on stderr, in the
build pinned here). A library should not write to a program's output, and ``sos-nav`` prints
its reports there, so the first import happens here with file descriptors 1 and 2 pointed at
``/dev/null`` (C's stdio buffers flushed before they are restored). Every later
``import pybullet`` takes the loaded module; errors raised by the import still propagate.
"""

from __future__ import annotations

import ctypes
import os
import sys


def _import_quietly() -> None:
    if "pybullet" in sys.modules:
        return
    try:
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError, AttributeError):  # no real descriptors (embedded, closed): import plainly
        import pybullet  # noqa: F401

        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import pybullet  # noqa: F401

        ctypes.CDLL(None).fflush(None)
    finally:
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


_import_quietly()
