"""The ``jaxpush`` command line (``jaxpush --help``): :func:`main`, one module per group of
verbs (``demo``, ``logs``: simulate, convert, estimate; ``calibrate``; ``vision``:
calibrate-camera, detect; ``live``: serve, replay) and their shared parts (``_common``)."""

from jaxpush.cli.main import main

__all__ = ["main"]
