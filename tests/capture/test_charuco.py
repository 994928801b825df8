"""ChArUco board spec, printable files at true scale, detection and the ground-truth view renderer."""
from __future__ import annotations

import re
import zlib

import cv2
import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from demodiffusion_core.capture.charuco import (
    BoardViewRenderer,
    CharucoBoardSpec,
    CharucoFinder,
    detect_board,
    render_board,
    save_board,
    save_board_pdf,
    save_board_png,
    to_gray_u8,
)
from demodiffusion_core.errors import ValidationError

SPEC = CharucoBoardSpec((7, 5), 0.04, 0.03, "DICT_5X5_100")
K = np.array([[600.0, 0.0, 321.7], [0.0, 598.0, 238.2], [0.0, 0.0, 1.0]])
PT_PER_M = 72 / 0.0254


def pose(rx: float, ry: float, rz: float, distance: float, spec: CharucoBoardSpec = SPEC) -> np.ndarray:
    """T_cam_board: board centre on the optical axis at `distance`, rotated by xyz Euler angles (deg)."""
    R = Rotation.from_euler("xyz", [rx, ry, rz], degrees=True).as_matrix()
    w, h = spec.size_m
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.0, 0.0, distance] - R @ [w / 2, h / 2, 0.0]
    return T


def test_spec_validation_and_parse() -> None:
    assert CharucoBoardSpec.parse("7x5", 0.04, 0.03, "DICT_5X5_100") == SPEC
    assert SPEC.n_corners == 24 and SPEC.inner_corners == (6, 4) and SPEC.size_m == pytest.approx((0.28, 0.2))
    with pytest.raises(ValidationError, match=r"'DICT_5X5_99' is not an ArUco dictionary, expected one of \[.*DICT_5X5_100"):
        CharucoBoardSpec((7, 5), 0.04, 0.03, "DICT_5X5_99")
    with pytest.raises(ValidationError, match="must fit inside its white square"):
        CharucoBoardSpec((7, 5), 0.04, 0.04, "DICT_5X5_100")
    with pytest.raises(ValidationError, match=r"DICT_4X4_50 has 50 markers, a 11x11 board needs 60"):
        CharucoBoardSpec((11, 11), 0.02, 0.015, "DICT_4X4_50")
    with pytest.raises(ValidationError, match=r"expected COLSxROWS"):
        CharucoBoardSpec.parse("7by5", 0.04, 0.03, "DICT_5X5_100")
    with pytest.raises(ValidationError, match="at least 2x2"):
        CharucoBoardSpec((1, 5), 0.04, 0.03, "DICT_5X5_100")
    with pytest.raises(ValidationError, match="square_size"):
        CharucoBoardSpec((7, 5), -0.04, 0.03, "DICT_5X5_100")


def test_corner_points_match_opencv() -> None:
    for spec in (SPEC, CharucoBoardSpec((6, 5), 0.05, 0.0375, "DICT_4X4_50")):
        ref = spec.board().getChessboardCorners()
        assert np.allclose(spec.corner_points(), ref, atol=1e-6)


def test_render_board_is_exact_and_detectable() -> None:
    img = render_board(SPEC, 60, margin_px=30)
    assert img.shape == (5 * 60 + 60, 7 * 60 + 60) and img.dtype == np.uint8
    det = detect_board(img, SPEC)
    assert det.n == 24 and det.markers == 17
    # Pixel (r, c) covers board x in [(c - m) / s, (c + 1 - m) / s): corner (X, Y) sits at c = X s + m - 0.5.
    s = 60 / SPEC.square_size
    expected = det.object_points[:, :2] * s + 30 - 0.5
    # (Sub-pixel refinement on a perfectly sharp image is only good to ~0.2 px, but unbiased.)
    assert np.abs(det.image_points - expected).max() < 0.25
    assert np.abs((det.image_points - expected).mean(0)).max() < 0.05
    assert np.array_equal(np.sort(det.ids), np.arange(24))


def test_png_prints_at_true_scale(tmp_path) -> None:
    printed = save_board_png(SPEC, tmp_path / "b.png", dpi=200, margin=0.01)
    im = Image.open(printed.path)
    assert im.info["dpi"] == pytest.approx((200, 200), abs=0.01)
    pps = round(0.04 / 0.0254 * 200)  # 315 px per 40 mm square (314.96)
    margin = round(0.01 / 0.0254 * 200)
    assert im.size == (7 * pps + 2 * margin, 5 * pps + 2 * margin) == printed.pixels
    assert printed.board_size_m == pytest.approx((7 * pps * 0.0254 / 200, 5 * pps * 0.0254 / 200))
    assert abs(printed.board_size_m[0] / 0.28 - 1) < 0.001
    det = detect_board(np.asarray(im), SPEC)
    assert det.n == 24
    spacing = np.diff(det.image_points[np.argsort(det.ids)][:6, 0])
    assert spacing == pytest.approx(np.full(5, pps), abs=0.05)
    with pytest.raises(ValidationError, match=r"dpi: 100 gives 157.48 pixels per 40 mm square, which rounds to 157"):
        save_board_png(SPEC, tmp_path / "c.png", dpi=100)


def _pdf_streams(data: bytes) -> list[bytes]:
    out = []
    for m in re.finditer(rb"stream\r?\n(.*?)\r?\nendstream", data, re.S):
        try:
            out.append(zlib.decompress(m.group(1)))
        except zlib.error:
            pass
    return out


def test_pdf_page_and_board_at_true_scale(tmp_path) -> None:
    printed = save_board_pdf(SPEC, tmp_path / "b.pdf", margin=0.015, caption_height=0.012)
    data = printed.path.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox \[ ([\d.\s]+) \]", data).group(1).split()]
    page_w, page_h = (0.28 + 0.03) * PT_PER_M, (0.20 + 0.03 + 0.012) * PT_PER_M
    assert box == pytest.approx([0, 0, page_w, page_h], abs=1e-3)
    assert printed.page_size_m == pytest.approx((0.31, 0.242))
    # The board image is drawn 280 x 200 mm at the margin: "1 0 0 1 x y cm W 0 0 -H 0 H cm /I1 Do".
    content = b"".join(s for s in _pdf_streams(data) if b" Do" in s)
    m = re.search(rb"1 0 0 1 ([\d.]+) ([\d.]+) cm ([\d.]+) 0 0\s+-([\d.]+) 0 [\d.]+ cm /I\d+ Do", content)
    assert m is not None, content[:400]
    x, y, w, h = (float(v) for v in m.groups())
    assert (x, y) == pytest.approx((0.015 * PT_PER_M, (0.015 + 0.012) * PT_PER_M), abs=1e-3)
    assert (w, h) == pytest.approx((0.28 * PT_PER_M, 0.20 * PT_PER_M), abs=1e-3)
    # The size is stated on the page (text is written glyph by glyph, so look for the digits).
    text = b"".join(re.findall(rb"\(([^)]*)\)", content)).replace(b" ", b"")
    assert b"board280x200mm" in text and b"DICT_5X5_100" in text


def test_save_board_by_extension(tmp_path) -> None:
    assert save_board(SPEC, tmp_path / "a.pdf").path.read_bytes()[:4] == b"%PDF"
    assert save_board(SPEC, tmp_path / "a.png").path.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValidationError, match=r"expected \.png or \.pdf"):
        save_board(SPEC, tmp_path / "a.svg")


@pytest.mark.parametrize("dist", [None, np.array([-0.2, 0.05, 0.001, -0.0008, 0.0])], ids=["pinhole", "distorted"])
def test_rendered_views_put_corners_where_opencv_projects_them(dist) -> None:
    """The renderer and detector agree with cv2.projectPoints: the ground truth is exact."""
    renderer = BoardViewRenderer(SPEC, K, dist, (640, 480), supersample=3)
    finder = CharucoFinder(SPEC)
    errors = []
    for args in [(0, 0, 0, 0.6), (30, 0, 10, 0.5), (-20, 35, -5, 0.7), (40, 20, 90, 0.8)]:
        T = pose(*args)
        det = finder.detect(renderer.render(T))
        assert det.n == 24
        ref, _ = cv2.projectPoints(det.object_points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K,
                                   np.zeros(5) if dist is None else dist)
        errors.append(np.linalg.norm(ref.reshape(-1, 2) - det.image_points, axis=1))
    errors = np.concatenate(errors)
    assert errors.mean() < 0.12 and errors.max() < 0.5
    # Not a tautology: a half-pixel convention slip would show up as a 0.5 px bias.
    shifted = np.linalg.norm(errors[:, None] + 0.5, axis=1)
    assert shifted.mean() > errors.mean() + 0.3


def test_detection_inputs() -> None:
    img = BoardViewRenderer(SPEC, K, None).render(pose(10, -10, 0, 0.6))
    finder = CharucoFinder(SPEC)
    gray = finder.detect(img)
    bgr = finder.detect(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    flt = finder.detect(img.astype(np.float32) / 255)
    u16 = finder.detect(img.astype(np.uint16) * 257)
    for d in (bgr, flt, u16):
        assert np.array_equal(d.ids, gray.ids) and np.abs(d.image_points - gray.image_points).max() < 0.05
    assert gray.image_size == (640, 480)
    empty = finder.detect(np.full((480, 640), 90, np.uint8))
    assert empty.n == 0 and empty.image_points.shape == (0, 2) and empty.collinear()
    other = CharucoFinder(CharucoBoardSpec((7, 5), 0.04, 0.03, "DICT_6X6_100")).detect(img)
    assert other.n == 0
    with pytest.raises(ValidationError, match=r"shape \(480, 640, 2\)"):
        to_gray_u8(np.zeros((480, 640, 2), np.uint8))
