"""Runs aniposelib's RANSAC triangulation on a prepared .npz; executed inside .venv-anipose.

aniposelib pulls opencv-contrib-python, which must not enter the project's .venv, so
`bench/triangulate.py` runs this file with the separate environment's Python:

    .venv-anipose/bin/python bench/anipose_runner.py IN.npz OUT.npz

IN.npz: K (C, 3, 3), dist (C, 5), rvec (C, 3), tvec (C, 3) (world -> camera), size
(C, 2) width/height, points (C, N, 2) pixels with NaN where not seen, repeats (),
warmup () points to triangulate first, untimed (jax compiles its kernels on first use).
OUT.npz: points3d (N, 3) (NaN where aniposelib gave none), errors (N,) its mean
reprojection error, seconds (the best time of `triangulate_ransac` alone), version.
This file imports nothing from the project.
"""
from __future__ import annotations

import sys
import time

import numpy as np


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: anipose_runner.py IN.npz OUT.npz", file=sys.stderr)
        return 2
    import aniposelib
    from aniposelib.cameras import Camera, CameraGroup

    data = np.load(argv[0])
    cams = [
        Camera(matrix=data["K"][c], dist=data["dist"][c], size=tuple(int(v) for v in data["size"][c]),
               rvec=data["rvec"][c], tvec=data["tvec"][c], name=f"cam{c}")
        for c in range(len(data["K"]))
    ]
    group = CameraGroup(cams)
    points = np.asarray(data["points"], float)
    warmup = int(data["warmup"])
    if warmup:
        group.triangulate_ransac(points[:, :warmup], undistort=True, min_cams=2, progress=False)
    best = np.inf
    out = errors = None
    for _ in range(int(data["repeats"])):
        start = time.perf_counter()
        p3d, _picked, _p2d, err = group.triangulate_ransac(points, undistort=True, min_cams=2, progress=False)
        best = min(best, time.perf_counter() - start)
        out, errors = p3d, err
    np.savez(argv[1], points3d=out, errors=errors, seconds=np.float64(best),
             version=np.str_(getattr(aniposelib, "__version__", "unknown")))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
