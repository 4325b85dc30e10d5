"""What the command groups share: the one-line usage and data errors, argument types, the
shape and surface choices, and the ``--params`` file."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, ``jaxpush: error: ...``, exit status 2."""

    def error(self, message):
        self.exit(2, f"jaxpush: error: {' '.join(str(message).split())}\n")


def int_at_least(low: int):
    """An argparse type: an integer >= ``low`` (a one-line usage error otherwise)."""

    def convert(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}; got {value}")
        return value

    convert.__name__ = f"integer >= {low}"
    return convert


def _number(text, what: str, accept) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}; got {text!r}") from None
    if not (math.isfinite(value) and accept(value)):
        raise argparse.ArgumentTypeError(f"must be {what}; got {text!r}")
    return value


def positive(text) -> float:
    """An argparse type: a finite number > 0."""
    return _number(text, "a finite number > 0", lambda v: v > 0)


def length(text) -> float:
    """An argparse type: a finite length > 0 (m)."""
    return _number(text, "a length > 0 in metres", lambda v: v > 0)


def length_at_most(most: float):
    """An argparse type: a finite length > 0 and <= ``most`` (m): a larger one is in mm."""

    def convert(text):
        return _number(text, f"a length > 0 and <= {most} in metres (a length in mm?)", lambda v: 0 < v <= most)

    convert.__name__ = "length"
    return convert


def finite(text) -> float:
    """An argparse type: a finite number."""
    return _number(text, "a finite number", lambda v: True)


positive.__name__, length.__name__, finite.__name__ = "positive number", "length", "finite number"


def add_shape(parser, **options) -> None:
    """``--shape``, one of the built-in shapes (argparse lists them on a wrong name)."""
    from jaxpush import shapes

    default = options.get("default")
    note = f" (default: {default})" if default else ""
    parser.add_argument("--shape", choices=shapes.names(), metavar="SHAPE",
                        help=f"the object, a built-in shape: {', '.join(shapes.names())}{note}", **options)


def add_surface(parser) -> None:
    """``--surface``, one of the simulator's table surfaces (default plywood)."""
    from jaxpush.sim import SURFACES

    parser.add_argument("--surface", default="plywood", choices=sorted(SURFACES), metavar="SURFACE",
                        help=f"table surface: {', '.join(sorted(SURFACES))} (default: %(default)s)")


def with_one_line_errors(command, args) -> int:
    """``command(args)``; a data error (``ValueError``, ``OSError``, ``SensorFault``: a faulty
    or unreadable file) prints one line, ``jaxpush: error: ...``, to stderr and returns 2."""
    from jaxpush.io.health import SensorFault

    try:
        return command(args)
    except (ValueError, OSError, SensorFault) as error:
        print(f"jaxpush: error: {' '.join(str(error).split())}", file=sys.stderr)
        return 2


class ParameterFile(NamedTuple):
    """A ``--params`` file, read and checked: its ``path``, parsed ``content`` and ``params``
    (without a shape: its own ``pressure_constant``)."""

    path: str
    content: dict
    params: object

    @property
    def motion_form(self) -> str:
        return self.params.motion_form

    def for_shape(self, shape):
        """The parameters for ``shape``: a calibration's file holds c per shape."""
        from jaxpush.params import Params

        return Params.from_dict(self.content, self.path, shape)


def load_params(parser, path) -> ParameterFile | None:
    """The parameter file ``path`` (``--params``), or None for None; ``parser.error`` (one
    line) when the file is missing or not a parameter file."""
    from jaxpush import params_file
    from jaxpush.params import Params

    if path is None:
        return None
    try:
        content = params_file.read(path)
        return ParameterFile(str(path), content, Params.from_dict(content, str(path)))
    except (OSError, ValueError) as error:
        parser.error(f"--params: {' '.join(str(error).split())}")


def params_for(run, loaded: ParameterFile | None, **defaults):
    """The parameters of ``loaded`` for the run's shape, or without a file
    ``run.default_params(**defaults)``."""
    return run.default_params(**defaults) if loaded is None else loaded.for_shape(run.shape)


def output_folder_problem(out: Path, flag: str = "--out") -> str | None:
    """Create ``out`` if missing and check that a file can be written in it; the problem in words, or None."""
    if out.exists() and not out.is_dir():
        return f"{flag} {str(out)!r}: exists and is not a folder"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"{flag} {str(out)!r}: cannot create the output folder ({e.strerror or e})"
    try:
        fd, probe = tempfile.mkstemp(dir=out, prefix=".jaxpush-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        return f"{flag} {str(out)!r}: the output folder is not writable ({e.strerror or e})"
    return None


def check_output_file(parser, path, flag: str = "-o") -> None:
    """``parser.error`` unless ``path`` names a regular file that can be written in an existing
    folder (nothing is left behind when it did not exist)."""
    output = Path(path)
    if output.is_dir():
        parser.error(f"{flag} {path}: is a folder; give a file name")
    refuse_special_file(parser, flag, path)
    if not output.parent.exists() and str(output.parent) not in ("", "."):
        parser.error(f"{flag} {path}: the folder {str(output.parent)!r} does not exist")
    try:
        existed = output.exists()
        with open(output, "ab"):
            pass
        if not existed:
            output.unlink()
    except OSError as error:
        parser.error(f"{flag} {path}: cannot write the file ({error.strerror or error})")


def check_input_file(parser, path) -> None:
    """``parser.error`` unless ``path`` is an existing file."""
    if Path(path).is_dir():
        parser.error(f"{path}: is a folder; give the files in it")
    if not Path(path).is_file():
        parser.error(f"{path}: no such file")


# -- outputs: never an input, replaced whole or not at all -----------------------------------
#
# The rule for every file a command writes: an output that is one of the command's inputs
# (the same path, or the same file through a hard or symbolic link) is refused before any
# work; an existing output is replaced only when the new one is complete (written to a
# temporary file beside it, then renamed over it), so a run that fails leaves it whole.


def same_file(a, b) -> bool:
    """Whether the paths ``a`` and ``b`` name one file: the same path, or (both existing) one
    file by identity, a hard link or a symbolic link included."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def refuse_special_file(parser, flag: str, path) -> None:
    """``parser.error`` when ``path`` exists and is not a regular file (a device, a pipe): an
    output is replaced by a rename (:func:`replacing`), which would put a file in its place."""
    if Path(path).exists() and not Path(path).is_dir() and not Path(path).is_file():
        parser.error(f"{flag} {path}: is not a regular file (a device or a pipe); give a file name")


def check_outputs(parser, outputs: dict, inputs: dict) -> None:
    """``parser.error`` (one line) when an output (``{flag: path}``; None: not written) is a
    device or a pipe (:func:`refuse_special_file`), is one of the inputs (``{what: path}``) or
    two outputs are one file."""
    outputs = {flag: path for flag, path in outputs.items() if path is not None}
    for flag, path in outputs.items():
        refuse_special_file(parser, flag, path)
        for what, source in inputs.items():
            if source is not None and same_file(path, source):
                parser.error(f"{flag} {path}: the output would overwrite the input ({what} {source})")
    flags = list(outputs)
    for i, a in enumerate(flags):
        for b in flags[i + 1:]:
            if same_file(outputs[a], outputs[b]):
                parser.error(f"{b} {outputs[b]}: the same file as {a} {outputs[a]}; give each output its own")


@contextlib.contextmanager
def replacing(path):
    """A temporary path beside ``path`` (the same suffix, so writers that go by it still do)
    to write the output to; when the block ends without an error it replaces ``path`` in one
    rename, with the permissions a new file would get; after an error it is removed and
    ``path`` is as it was."""
    path = Path(path)
    fd, temporary = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.",
                                     suffix=path.suffix)
    os.close(fd)
    temporary = Path(temporary)
    try:
        yield temporary
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(temporary, 0o666 & ~mask)
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)


OFFSET_SIGMAS = (20.0, 20.0, 2.0)  # mm, mm, deg: the camera offset's prior for a bare --camera-offset


def offset_sigmas(text) -> tuple[float, float, float]:
    """An argparse type: the camera offset prior's σ as ``X,Y,THETA`` (mm, mm, deg), each > 0."""
    parts = str(text).split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"must be three σ, X,Y,THETA in mm, mm, deg (e.g. 20,20,2); got {text!r}")
    return tuple(_number(p, "a σ > 0 (mm, mm, deg)", lambda v: v > 0) for p in parts)


offset_sigmas.__name__ = "X,Y,THETA"


def add_camera_offset(parser, default_on: bool = False) -> None:
    """``--camera-offset [X,Y,THETA]``: learn the camera's offset with the poses
    (``Params.camera_offset_prior`` with these σ, mm, mm, deg)."""
    sigmas = ",".join(f"{s:g}" for s in OFFSET_SIGMAS)
    if default_on:
        parser.add_argument("--camera-offset", type=offset_sigmas, default=OFFSET_SIGMAS, metavar="X,Y,THETA",
                            help=f"σ of the camera offset's prior, mm, mm, deg (default: {sigmas})")
    else:
        parser.add_argument("--camera-offset", type=offset_sigmas, nargs="?", const=OFFSET_SIGMAS, default=None,
                            metavar="X,Y,THETA", help="learn the camera's offset from touch while estimating, with "
                                                      f"a prior of these σ, mm, mm, deg (default when given bare: "
                                                      f"{sigmas})")


def with_camera_offset(params, sigmas):
    """``params`` with the camera offset's prior of ``sigmas`` (mm, mm, deg), or as they are for None."""
    if sigmas is None:
        return params
    from jaxpush.noise import NoiseModel

    x, y, theta = sigmas
    prior = NoiseModel.from_sigmas([x * 1e-3, y * 1e-3, math.radians(theta)], name="camera_offset_prior")
    return params.replace(camera_offset_prior=prior)


def describe_offset(offset, covariance) -> str:
    """A learnt camera offset (3,) with the σ of its covariance (3, 3), in words (mm, mm, deg)."""
    import numpy as np

    offset = np.asarray(offset)
    sigma = np.sqrt(np.diag(np.asarray(covariance)))
    return (f"x {offset[0] * 1e3:+.2f} ± {sigma[0] * 1e3:.2f} mm, y {offset[1] * 1e3:+.2f} ± {sigma[1] * 1e3:.2f} mm, "
            f"θ {math.degrees(offset[2]):+.3f} ± {math.degrees(sigma[2]):.3f} deg")
