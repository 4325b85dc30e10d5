"""The ChArUco calibration board: a chessboard whose white squares hold ArUco markers, so that
every corner is identified even when the board is partly out of the image or turned."""

from __future__ import annotations

import dataclasses

import cv2

from jaxpush._checks import plausible_length

__all__ = ["CharucoBoard"]

MAX_SQUARE_SIZE = 1.0  # m: a board square larger than this is a length in mm


@dataclasses.dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``squares`` (columns, rows) of side ``square_size`` (m), markers of
    side ``marker_size`` (m, < square_size) from the ArUco dictionary ``dictionary`` (a
    ``cv2.aruco.DICT_*`` name; the default differs from the object tags' 36h11, so a board
    marker is never taken for an object's tag). Board frame (OpenCV's): origin at the board's
    top-left outer corner as printed, x to the right, y down, z into the board (m)."""

    squares: tuple[int, int] = (7, 5)
    square_size: float = 0.030
    marker_size: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self):
        cols, rows = self.squares
        if min(cols, rows) < 3:
            raise ValueError(f"CharucoBoard.squares must be at least 3 x 3; got {self.squares}")
        for name in ("square_size", "marker_size"):
            plausible_length(getattr(self, name), f"CharucoBoard.{name}", MAX_SQUARE_SIZE)
        if not (self.square_size > 0 and 0 < self.marker_size < self.square_size):
            raise ValueError(f"CharucoBoard: need square_size > marker_size > 0 (m); got {self.square_size!r}, "
                             f"{self.marker_size!r}")
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"CharucoBoard.dictionary: unknown ArUco dictionary {self.dictionary!r}")

    @property
    def size_m(self) -> tuple[float, float]:
        """The board's (width, height) (m), its squares only."""
        return self.squares[0] * self.square_size, self.squares[1] * self.square_size

    def cv(self):
        """The ``cv2.aruco.CharucoBoard``."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_size, self.marker_size, dictionary)

    def image(self, pixels_per_square: int):
        """The printed board (rows·p, columns·p) uint8, ``p = pixels_per_square``, no margin."""
        cols, rows = self.squares
        p = int(pixels_per_square)
        return self.cv().generateImage((cols * p, rows * p), marginSize=0, borderBits=1)
