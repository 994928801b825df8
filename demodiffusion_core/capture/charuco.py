"""ChArUco boards: the specification, printable renderings, and corner detection.

A ChArUco board is a chessboard of `cols x rows` squares whose white squares carry
ArUco markers. Its inner chessboard corners are the calibration points; the markers
identify them, so a partly visible or rotated board still gives labelled corners.

Board frame (OpenCV's): origin at the outer top-left corner of the chessboard as
printed, x along the columns (to the right), y along the rows (down the page), z into
the board (x cross y), metres. Inner corner `i` sits at
    (square_size * (1 + i % (cols - 1)), square_size * (1 + i // (cols - 1)), 0).

OpenCV 5 API (DESIGN.md section 7): `CharucoDetector.detectBoard`, then
`board.matchImagePoints` for the object/image point pairs.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import ValidationError

METRES_PER_INCH = 0.0254
POINTS_PER_INCH = 72.0

#: The predefined ArUco dictionaries, by OpenCV's constant name.
DICTIONARIES: dict[str, int] = {
    name: int(getattr(cv2.aruco, name))
    for name in sorted(dir(cv2.aruco))
    if name.startswith("DICT_") and name.upper() == name
}


def _dictionary_size(name: str) -> int:
    return int(cv2.aruco.getPredefinedDictionary(DICTIONARIES[name]).bytesList.shape[0])


@dataclass(frozen=True)
class CharucoBoardSpec:
    """A ChArUco board.

    Attributes:
        squares: (cols, rows) chessboard squares, each >= 2 (cols along x).
        square_size: side of a chessboard square, metres.
        marker_size: side of an ArUco marker (inside a white square), metres.
        dictionary: the ArUco dictionary's OpenCV name, e.g. "DICT_5X5_100".
        legacy_pattern: OpenCV < 4.6 layout for boards with an even number of rows
            (only needed for boards printed by old tools).
    """

    squares: tuple[int, int] = (7, 5)
    square_size: float = 0.04
    marker_size: float = 0.03
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False

    def __post_init__(self) -> None:
        sq = tuple(self.squares)
        if len(sq) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in sq):
            raise ValidationError(f"squares: {self.squares!r}, expected (cols, rows) integers such as (7, 5)")
        cols, rows = int(sq[0]), int(sq[1])
        if cols < 2 or rows < 2:
            raise ValidationError(f"squares: {cols}x{rows}, expected at least 2x2 squares (one inner corner)")
        object.__setattr__(self, "squares", (cols, rows))
        for attr in ("square_size", "marker_size"):
            v = float(getattr(self, attr))
            if not np.isfinite(v) or v <= 0:
                raise ValidationError(f"{attr}: {getattr(self, attr)!r}, expected a positive length in metres")
            object.__setattr__(self, attr, v)
        if self.marker_size >= self.square_size:
            raise ValidationError(
                f"marker_size: {self.marker_size} m is not smaller than square_size {self.square_size} m; "
                "the marker must fit inside its white square"
            )
        if self.dictionary not in DICTIONARIES:
            raise ValidationError(
                f"dictionary: {self.dictionary!r} is not an ArUco dictionary, expected one of {sorted(DICTIONARIES)}"
            )
        need = (cols * rows) // 2
        have = _dictionary_size(self.dictionary)
        if need > have:
            raise ValidationError(
                f"dictionary: {self.dictionary} has {have} markers, a {cols}x{rows} board needs {need}; "
                "use a larger dictionary (e.g. DICT_5X5_250)"
            )

    @classmethod
    def parse(cls, squares: str, square_size: float, marker_size: float, dictionary: str,
              legacy_pattern: bool = False) -> "CharucoBoardSpec":
        """Build a spec from the command line's "7x5" form of `squares`."""
        parts = str(squares).lower().replace("*", "x").split("x")
        try:
            cols, rows = (int(p) for p in parts)
        except ValueError:
            raise ValidationError(f"squares: {squares!r}, expected COLSxROWS such as 7x5") from None
        return cls((cols, rows), square_size, marker_size, dictionary, legacy_pattern)

    @property
    def inner_corners(self) -> tuple[int, int]:
        """(cols - 1, rows - 1) inner chessboard corners."""
        return self.squares[0] - 1, self.squares[1] - 1

    @property
    def n_corners(self) -> int:
        return self.inner_corners[0] * self.inner_corners[1]

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the chessboard, metres (without any printed margin)."""
        return self.squares[0] * self.square_size, self.squares[1] * self.square_size

    def corner_points(self) -> np.ndarray:
        """(n_corners, 3) float64 inner-corner positions in the board frame, metres (index = corner id)."""
        nx, _ = self.inner_corners
        i = np.arange(self.n_corners)
        return np.stack([self.square_size * (1 + i % nx), self.square_size * (1 + i // nx), np.zeros(len(i))], 1)

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object (made fresh: OpenCV objects are mutable)."""
        b = cv2.aruco.CharucoBoard(
            self.squares, self.square_size, self.marker_size,
            cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary]),
        )
        b.setLegacyPattern(self.legacy_pattern)
        return b

    def to_dict(self) -> dict:
        return {"squares": list(self.squares), "square_size": self.square_size, "marker_size": self.marker_size,
                "dictionary": self.dictionary, "legacy_pattern": self.legacy_pattern}

    def describe(self) -> str:
        w, h = self.size_m
        return (f"ChArUco {self.squares[0]}x{self.squares[1]} squares of {1000 * self.square_size:g} mm, "
                f"markers {1000 * self.marker_size:g} mm, {self.dictionary}; board {1000 * w:g} x {1000 * h:g} mm")


# --------------------------------------------------------------------------- rendering


def render_board(spec: CharucoBoardSpec, pixels_per_square: int, margin_px: int = 0) -> np.ndarray:
    """The board as a uint8 grayscale image, exactly `pixels_per_square` per square.

    Returns:
        (rows * pps + 2 margin, cols * pps + 2 margin) uint8 image. The chessboard's outer
        edge lies on pixel boundaries: pixel (r, c) covers board-frame
        x in [(c - margin) / s, (c + 1 - margin) / s), s = pps / square_size pixels/metre.
    """
    pps = int(pixels_per_square)
    if pps < 8:
        raise ValidationError(f"pixels_per_square: {pixels_per_square!r}, expected >= 8 so markers stay legible")
    margin = int(margin_px)
    if margin < 0:
        raise ValidationError(f"margin_px: {margin_px!r}, expected >= 0")
    cols, rows = spec.squares
    size = (cols * pps + 2 * margin, rows * pps + 2 * margin)
    return spec.board().generateImage(size, marginSize=margin, borderBits=1)


@dataclass(frozen=True)
class BoardPrint:
    """A written board file.

    Attributes:
        path: the file.
        page_size_m: (width, height) of the page (board plus margins and caption), metres.
        board_size_m: (width, height) of the chessboard, metres.
        pixels: (width, height) of a PNG, or None for a PDF.
        dpi: the PNG's print resolution (stored in the file), or None for a PDF.
    """

    path: Path
    page_size_m: tuple[float, float]
    board_size_m: tuple[float, float]
    pixels: tuple[int, int] | None = None
    dpi: float | None = None

    def to_dict(self) -> dict:
        d = {"path": str(self.path), "page_size_mm": [round(1000 * v, 4) for v in self.page_size_m],
             "board_size_mm": [round(1000 * v, 4) for v in self.board_size_m]}
        if self.pixels is not None:
            d |= {"pixels": list(self.pixels), "dpi": self.dpi}
        return d


def save_board_png(spec: CharucoBoardSpec, path: str | os.PathLike, dpi: float = 300.0,
                   margin: float = 0.01) -> BoardPrint:
    """Write the board as a PNG that prints at true scale at `dpi` (stored in the file).

    The square size in pixels is rounded to an integer; `ValidationError` if that changes
    the printed square size by more than 0.1% (a scale error that large already moves a
    camera 1 m away by 1 mm; ask for another dpi then). Printers scale too: measure a
    printed square and calibrate with the measured size.

    Args:
        dpi: print resolution, dots per inch.
        margin: white border around the board, metres.
    """
    from PIL import Image

    dpi = float(dpi)
    if not np.isfinite(dpi) or dpi <= 0:
        raise ValidationError(f"dpi: {dpi!r}, expected a positive resolution")
    exact = spec.square_size / METRES_PER_INCH * dpi
    pps = int(round(exact))
    if pps < 8 or abs(pps - exact) / exact > 0.001:
        raise ValidationError(
            f"dpi: {dpi:g} gives {exact:.2f} pixels per {1000 * spec.square_size:g} mm square, which rounds to "
            f"{pps} ({100 * abs(pps - exact) / exact:.2f}% off); expected a dpi where a square is a whole number "
            "of pixels within 0.1% (try 300 or 600)"
        )
    margin_px = int(round(margin / METRES_PER_INCH * dpi))
    img = render_board(spec, pps, margin_px)
    h, w = img.shape

    def write(f) -> None:
        Image.fromarray(img).save(f, format="PNG", dpi=(dpi, dpi))

    out = atomic_write(path, write)
    px_m = METRES_PER_INCH / dpi
    return BoardPrint(out, (w * px_m, h * px_m), (spec.squares[0] * pps * px_m, spec.squares[1] * pps * px_m),
                      (w, h), dpi)


def save_board_pdf(spec: CharucoBoardSpec, path: str | os.PathLike, margin: float = 0.015,
                   caption_height: float = 0.012, raster_dpi: float = 200.0) -> BoardPrint:
    """Write a one-page PDF: the board at true scale, with its size and a 50 mm check bar printed below.

    Page size = (board width + 2 margin, board height + 2 margin + caption_height), in
    points = metres / 0.0254 * 72. Print it at 100% ("actual size", no fit-to-page).

    Args:
        margin: white border around the board, metres.
        caption_height: band below the board for the caption, metres.
        raster_dpi: resolution of the embedded board image (drawn without resampling).
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    bw, bh = spec.size_m
    pw, ph = bw + 2 * margin, bh + 2 * margin + caption_height
    inch = METRES_PER_INCH
    fig = Figure(figsize=(pw / inch, ph / inch))
    bottom = margin + caption_height
    ax = fig.add_axes((margin / pw, bottom / ph, bw / pw, bh / ph))
    pps = max(8, int(round(spec.square_size / inch * raster_dpi)))
    ax.imshow(render_board(spec, pps), cmap="gray", vmin=0, vmax=255, interpolation="none",
              extent=(0, bw, bh, 0), aspect="auto")
    ax.set_axis_off()
    # Caption and a 50 mm bar to check the print scale with a ruler.
    bar = min(0.05, bw)
    fig.add_artist(Rectangle((margin / pw, (margin + 0.35 * caption_height) / ph), bar / pw,
                             0.25 * caption_height / ph, transform=fig.transFigure, color="black"))
    fig.text((margin + bar + 0.004) / pw, (margin + 0.47 * caption_height) / ph,
             f"{1000 * bar:g} mm   |   {spec.describe()}   |   print at 100% (actual size)",
             fontsize=6, va="center", ha="left")

    def write(f) -> None:
        fig.savefig(f, format="pdf", dpi=raster_dpi)

    out = atomic_write(path, write)
    return BoardPrint(out, (pw, ph), (bw, bh))


def save_board(spec: CharucoBoardSpec, path: str | os.PathLike, dpi: float = 300.0, margin: float = 0.015) -> BoardPrint:
    """Write a PNG or a PDF, by the extension of `path`."""
    suffix = Path(path).suffix.lower()
    if suffix == ".png":
        return save_board_png(spec, path, dpi=dpi, margin=margin)
    if suffix == ".pdf":
        return save_board_pdf(spec, path, margin=margin)
    raise ValidationError(f"{path}: extension {suffix or '(none)'!r}, expected .png or .pdf")


# --------------------------------------------------------------------------- detection


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """The board's inner corners found in one image.

    Attributes:
        ids: (N,) int corner ids (see the module docstring for their board positions).
        image_points: (N, 2) float64 pixels, OpenCV's convention (pixel centres at integers).
        object_points: (N, 3) float64 board-frame positions, metres.
        image_size: (width, height) of the image, pixels.
        markers: number of ArUco markers found.
    """

    ids: np.ndarray
    image_points: np.ndarray
    object_points: np.ndarray
    image_size: tuple[int, int]
    markers: int

    @property
    def n(self) -> int:
        return len(self.ids)

    def collinear(self) -> bool:
        """True when the corners lie on one row or one column (no pose or homography from them)."""
        if self.n < 3:
            return True
        obj = self.object_points[:, :2]
        return bool(np.ptp(obj[:, 0]) < 1e-9 or np.ptp(obj[:, 1]) < 1e-9)


class CharucoFinder:
    """Detects one board in images; reuses the OpenCV detector across calls."""

    def __init__(self, spec: CharucoBoardSpec) -> None:
        self.spec = spec
        self._board = spec.board()
        params = cv2.aruco.CharucoParameters()
        params.tryRefineMarkers = True
        detector_params = cv2.aruco.DetectorParameters()
        self._detector = cv2.aruco.CharucoDetector(self._board, params, detector_params)
        self._points = spec.corner_points()

    def detect(self, image: np.ndarray) -> BoardDetection:
        """Find the board's corners.

        Args:
            image: (H, W) grayscale or (H, W, 3) BGR, uint8 (other integer or float
                images are scaled to 0..255).

        Returns:
            A detection, possibly with 0 corners when the board is not there.
        """
        gray = to_gray_u8(image)
        corners, ids, _, marker_ids = self._detector.detectBoard(gray)
        h, w = gray.shape
        n_markers = 0 if marker_ids is None else len(marker_ids)
        if ids is None or len(ids) == 0:
            return BoardDetection(np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 3)), (w, h), n_markers)
        obj, img = self._board.matchImagePoints(corners, ids)
        ids = ids.reshape(-1).astype(int)
        obj = obj.reshape(-1, 3).astype(np.float64)
        # matchImagePoints gives float32 board positions; use the exact float64 ones.
        exact = self._points[ids]
        if not np.allclose(obj, exact, atol=1e-6):  # pragma: no cover - guards the id convention
            raise ValidationError("board corner ids do not match the expected board layout")
        return BoardDetection(ids, img.reshape(-1, 2).astype(np.float64), exact, (w, h), n_markers)


def detect_board(image: np.ndarray, spec: CharucoBoardSpec) -> BoardDetection:
    """One-off detection (use `CharucoFinder` for many images)."""
    return CharucoFinder(spec).detect(image)


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) image -> (H, W) uint8 grayscale."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or min(img.shape) < 8:
        raise ValidationError(f"image: shape {img.shape}, expected (H, W) grayscale or (H, W, 3) BGR")
    if img.dtype == np.uint8:
        return img
    if np.issubdtype(img.dtype, np.integer):
        return (img.astype(np.float64) * (255.0 / np.iinfo(img.dtype).max)).round().astype(np.uint8)
    if np.issubdtype(img.dtype, np.floating):
        hi = 1.0 if float(np.nanmax(img)) <= 1.0 else 255.0
        return np.clip(np.nan_to_num(img) * (255.0 / hi), 0, 255).round().astype(np.uint8)
    raise ValidationError(f"image: dtype {img.dtype}, expected uint8 (or another integer/float type)")


# --------------------------------------------------------------------------- synthetic views


class BoardViewRenderer:
    """Ground-truth images of a board seen by one virtual camera, for testing calibration.

    Each output pixel is the mean of a supersample x supersample block of point samples
    of the printed board (with a white quiet zone of half a square), so edges are
    anti-aliased the way a sensor integrates them. Pixel centres sit at integer
    coordinates (OpenCV's convention) at every stage: the supersampled camera has
    K_s = S K with S = [[s, 0, (s-1)/2], [0, s, (s-1)/2], [0, 0, 1]]. Without distortion
    the board image is warped with the exact homography (`cv2.warpPerspective`); with
    distortion every supersampled pixel is undistorted once per camera
    (`cv2.undistortPoints` iterated to 1e-10 px), and each view intersects those rays
    with its board plane (`cv2.remap`). Corners land where `cv2.projectPoints` puts them.

    Args:
        spec: the board.
        K: (3, 3) intrinsics, pixels.
        dist: (5,) OpenCV distortion (k1, k2, p1, p2, k3), or None for none.
        image_size: (width, height), pixels.
        supersample: samples per pixel along each axis.
        pixels_per_square: resolution of the board texture.
        background: gray level outside the board.
    """

    def __init__(self, spec: CharucoBoardSpec, K: np.ndarray, dist: np.ndarray | None,
                 image_size: tuple[int, int] = (640, 480), *, supersample: int = 4,
                 pixels_per_square: int = 160, background: int = 110) -> None:
        self.K = np.asarray(K, np.float64)
        self.dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).reshape(-1)
        self.size = (int(image_size[0]), int(image_size[1]))
        self.supersample = s = int(supersample)
        self.background = int(background)
        margin = pixels_per_square // 2
        self.texture = render_board(spec, pixels_per_square, margin)
        ppm = pixels_per_square / spec.square_size  # texture pixels per metre
        # Texture pixel (u, v) centre <-> board point ((u + 0.5 - margin) / ppm, (v + 0.5 - margin) / ppm).
        self._A = np.array([[1 / ppm, 0, (0.5 - margin) / ppm], [0, 1 / ppm, (0.5 - margin) / ppm], [0, 0, 1]])
        S = np.array([[s, 0, (s - 1) / 2], [0, s, (s - 1) / 2], [0, 0, 1]])
        self._Ks = S @ self.K
        self._rays = None
        if np.any(self.dist):
            w, h = self.size[0] * s, self.size[1] * s
            u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            pix = np.stack([u.ravel(), v.ravel()], 1).reshape(-1, 1, 2)
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
            xy = cv2.undistortPoints(pix, self._Ks, self.dist, None, None, None, crit).reshape(-1, 2)
            self._rays = np.column_stack([xy, np.ones(len(xy))]).astype(np.float32).reshape(-1, 1, 3)  # camera rays

    def render(self, T_cam_board: np.ndarray) -> np.ndarray:
        """(height, width) uint8 grayscale view of the board at pose T_cam_board (board -> camera, metres)."""
        T = np.asarray(T_cam_board, np.float64)
        w, h = self.size
        s = self.supersample
        Hn = np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]])  # board (X, Y, 1) -> camera ray
        th, tw = self.texture.shape
        if self._rays is None:
            corners = np.array([[0, 0, 1], [tw, 0, 1], [0, th, 1], [tw, th, 1]], float) - [0.5, 0.5, 0]
            if np.any((Hn @ self._A @ corners.T)[2] <= 0):
                raise ValidationError("T_cam_board: part of the board is behind the camera, expected it in front")
            hi = cv2.warpPerspective(self.texture, self._Ks @ Hn @ self._A, (w * s, h * s), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=self.background)
        else:
            M = np.linalg.inv(Hn @ self._A).astype(np.float32)  # camera ray -> texture pixel (homogeneous)
            tex = cv2.transform(self._rays, M).reshape(-1, 3)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / tex[:, 2]
            mx, my = tex[:, 0] * inv, tex[:, 1] * inv
            behind = ~(tex[:, 2] > 0)  # rays that meet the board plane behind the camera
            mx[behind] = my[behind] = -1e6
            hi = cv2.remap(self.texture, mx.reshape(h * s, w * s), my.reshape(h * s, w * s), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=self.background)
        return cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else hi
