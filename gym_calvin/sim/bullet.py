"""PyBullet for the whole package, imported without the line its C module prints on import.

pybullet's module initialisation writes "pybullet build time: <date>" from C (to stdout in some
releases, stderr in others), below Python's `sys.stdout`, so it would open the output of every
command that builds a scene and land in piped output. Every gym_calvin module takes `pybullet` from
here, so the first import, wherever it happens, is this quiet one.
"""

from __future__ import annotations

import ctypes
import os
import sys

_STREAMS = (1, 2)  # the file descriptors of stdout and stderr


def _import_quietly():
    """`import pybullet` with stdout and stderr pointed at os.devnull for the import only."""
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    saved = [os.dup(fd) for fd in _STREAMS]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in _STREAMS:
            os.dup2(devnull, fd)
        import pybullet

        ctypes.CDLL(None).fflush(None)  # what C's stdio buffered goes to os.devnull too
    finally:
        for fd, copy in zip(_STREAMS, saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)
    return pybullet


pybullet = _import_quietly()
