"""One colour scheme for every drawing of TCP paths: the studio's 3D view, its legend,
the command-line plots (`retarget --plot`, `rollout --plot`) and the MCAP scene
entities. Each path set has a colour and a gripper-closed style:

| path | drawn as | gripper closed |
|---|---|---|
| retargeted (the demo, k = 0) | blue dots / dotted line | larger orange dots |
| refined preview (one k, one seed) | red-orange solid line | thicker purple stretches |
| executed (a rollout) | near-black solid line | thicker teal stretches |
| base-policy prior cloud (k = 1) | small grey dots | larger dark-grey dots |

Colours are 8-bit RGB; `unit` converts them for matplotlib and Foxglove.
"""
from __future__ import annotations

RGB = tuple[int, int, int]

RETARGETED: RGB = (40, 110, 230)
RETARGETED_CLOSED: RGB = (245, 150, 20)
REFINED: RGB = (225, 70, 40)
REFINED_CLOSED: RGB = (140, 30, 160)
EXECUTED: RGB = (30, 30, 30)
EXECUTED_CLOSED: RGB = (0, 150, 140)
PRIOR: RGB = (150, 150, 150)
PRIOR_CLOSED: RGB = (70, 70, 70)
HAND: RGB = (250, 200, 160)


def unit(rgb: RGB, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """(r, g, b, a) in [0, 1] of an 8-bit colour (matplotlib, Foxglove)."""
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0, float(alpha))
