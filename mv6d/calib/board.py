"""The ChArUco calibration board: its specification, its OpenCV object and a printable image.

Board frame (OpenCV's, for ``cv2.aruco.CharucoBoard``): origin at the outer top-left corner of
the checkerboard, x along the columns (to the right on the printed sheet), y along the rows
(down the sheet), z into the board (x cross y), metres. A camera in front of the board sees it
with z_cam roughly along +z_board. The top-left square is black; markers sit in the white ones.

``cv2`` is imported inside the functions so that ``mv6d --help`` does not pay for it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["BoardSpec", "DICTIONARY_SIZES", "make_board", "board_corners_m", "board_image"]

DICTIONARY_SIZES: dict[str, int] = {
    **{f"DICT_{b}X{b}_{n}": n for b in (4, 5, 6, 7) for n in (50, 100, 250, 1000)},
    "DICT_ARUCO_ORIGINAL": 1024,
    "DICT_APRILTAG_16h5": 30,
    "DICT_APRILTAG_25h9": 35,
    "DICT_APRILTAG_36h10": 2320,
    "DICT_APRILTAG_36h11": 587,
}
"""ArUco dictionaries of ``cv2.aruco`` by name, with their number of markers (a board of
``squares_x * squares_y // 2`` markers must fit)."""


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares, markers from ``dictionary``."""

    squares_x: int = 7
    """Number of squares along x (columns of the printed sheet), >= 2."""
    squares_y: int = 5
    """Number of squares along y (rows), >= 2."""
    square_m: float = 0.04
    """Side of one checkerboard square, metres, as MEASURED on the print."""
    marker_m: float = 0.03
    """Side of one ArUco marker, metres (< square_m)."""
    dictionary: str = "DICT_5X5_100"
    """Name of the ArUco dictionary in ``cv2.aruco`` (a key of ``DICTIONARY_SIZES``)."""
    legacy_pattern: bool = False
    """Boards printed by OpenCV < 4.6 or calib.io with an EVEN number of rows use the old layout;
    with the wrong setting markers are found but no corners (odd row counts are unaffected)."""

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 2:
                raise ValueError(f"BoardSpec.{name} must be an integer >= 2, got {value!r}")
            object.__setattr__(self, name, int(value))
        for name in ("square_m", "marker_m"):
            value = getattr(self, name)
            ok = not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value) and value > 0
            if not ok:
                raise ValueError(f"BoardSpec.{name} must be a finite number > 0 (metres), got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.marker_m >= self.square_m:
            raise ValueError(
                f"BoardSpec.marker_m ({self.marker_m} m) must be smaller than square_m ({self.square_m} m)"
            )
        if self.square_m > 1.0:
            raise ValueError(f"BoardSpec.square_m is {self.square_m} m: give metres, not millimetres")
        if self.dictionary not in DICTIONARY_SIZES:
            raise ValueError(f"BoardSpec.dictionary {self.dictionary!r} is not one of {', '.join(DICTIONARY_SIZES)}")
        if self.n_markers > DICTIONARY_SIZES[self.dictionary]:
            raise ValueError(
                f"a {self.squares_x}x{self.squares_y} board needs {self.n_markers} markers, but "
                f"{self.dictionary} has {DICTIONARY_SIZES[self.dictionary]}"
            )
        if not isinstance(self.legacy_pattern, bool):
            raise ValueError(f"BoardSpec.legacy_pattern must be true or false, got {self.legacy_pattern!r}")

    @property
    def n_markers(self) -> int:
        """Number of ArUco markers on the board (one per white square)."""
        return self.squares_x * self.squares_y // 2

    @property
    def n_corners(self) -> int:
        """Number of inner checkerboard corners (the points a pose is computed from)."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """``(width, height)`` of the checkerboard, metres."""
        return (self.squares_x * self.square_m, self.squares_y * self.square_m)

    def describe(self) -> str:
        """One line, e.g. ``7x5 squares of 40.0 mm, markers 30.0 mm, DICT_5X5_100``."""
        legacy = ", legacy pattern" if self.legacy_pattern else ""
        return (
            f"{self.squares_x}x{self.squares_y} squares of {self.square_m * 1000:.1f} mm, "
            f"markers {self.marker_m * 1000:.1f} mm, {self.dictionary}{legacy}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (the ``board`` entry of a calibration file)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Any, where: str = "board") -> BoardSpec:
        """Build from ``to_dict``'s output; ValueError naming ``where`` and the field otherwise."""
        if not isinstance(data, dict):
            raise ValueError(f"{where} must be an object with the board fields, got {type(data).__name__}")
        fields = cls.__dataclass_fields__
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {', '.join(unknown)} (expected {', '.join(fields)})")
        # A missing size must not fall back to the default board silently; only the pattern flag may.
        missing = [name for name in fields if name not in data and name != "legacy_pattern"]
        if missing:
            raise ValueError(f"{where}: field(s) {', '.join(missing)} missing")
        try:
            return cls(**data)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None


def make_board(spec: BoardSpec) -> Any:
    """The ``cv2.aruco.CharucoBoard`` of ``spec``."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
    board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_m, spec.marker_m, dictionary)
    board.setLegacyPattern(spec.legacy_pattern)
    return board


def board_corners_m(spec: BoardSpec) -> np.ndarray:
    """``(n_corners, 3)`` float64 inner corners in the board frame, metres, indexed by ChArUco id.

    Id ``i`` lies at ``((i % (squares_x - 1) + 1) * square_m, (i // (squares_x - 1) + 1) * square_m, 0)``.
    """
    i = np.arange(spec.n_corners)
    nx = spec.squares_x - 1
    return np.stack([(i % nx + 1) * spec.square_m, (i // nx + 1) * spec.square_m, np.zeros(len(i))], axis=-1)


def board_image(spec: BoardSpec, px_per_m: float, margin_m: float = 0.0) -> np.ndarray:
    """Render the board for printing (or for synthetic test views).

    The checkerboard is ``round(squares_x * square_m * px_per_m)`` x
    ``round(squares_y * square_m * px_per_m)`` pixels inside a white margin of
    ``round(margin_m * px_per_m)`` pixels. Where ``square_m * px_per_m`` is a whole number the
    scale is exact: the board point ``(x, y)`` (metres) lies at pixel
    ``(u, v) = (x * px_per_m + margin_px - 0.5, y * px_per_m + margin_px - 0.5)`` (pixel centres
    at integers). Print at 100 % and measure a square: the measured size is ``square_m``.

    Args:
        spec: the board.
        px_per_m: pixels per metre (> 0), e.g. ``300 / 0.0254`` for 300 dpi.
        margin_m: white border around the board, metres (>= 0); a quiet zone helps detection
            of the outer markers.

    Returns:
        ``(H, W)`` uint8 greyscale image, 0 black and 255 white.
    """
    import cv2

    if not (math.isfinite(px_per_m) and px_per_m > 0):
        raise ValueError(f"px_per_m must be a finite number > 0, got {px_per_m}")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(f"margin_m must be a finite number >= 0, got {margin_m}")
    width_m, height_m = spec.size_m
    w, h = round(width_m * px_per_m), round(height_m * px_per_m)
    if min(spec.marker_m * px_per_m, w, h) < 16:
        raise ValueError(
            f"px_per_m = {px_per_m:g} draws markers of {spec.marker_m * px_per_m:.1f} px: too small to decode; use more"
        )
    if w * h > 30000 * 30000:
        raise ValueError(f"px_per_m = {px_per_m:g} makes a {w}x{h} image: too large")
    board = make_board(spec).generateImage((w, h), marginSize=0, borderBits=1)
    margin = round(margin_m * px_per_m)
    return cv2.copyMakeBorder(board, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
