"""The 21-keypoint hand skeleton's topology: which keypoints form each finger.

Keypoint layout: 0 = wrist, then 4 per finger from the base to the tip (thumb 1-4,
index 5-8, middle 9-12, ring 13-16, pinky 17-20). Used to draw the hand (logs, the
studio), to measure bones (plausibility, the synthetic human) and to build hands.
"""
from __future__ import annotations

#: Finger names, in keypoint order.
FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
#: Keypoint indices of each finger's chain, from the wrist (0) to the tip.
CHAINS: tuple[tuple[int, ...], ...] = tuple((0, 4 * f + 1, 4 * f + 2, 4 * f + 3, 4 * f + 4) for f in range(5))
#: Every bone (parent, child) of the skeleton, finger by finger: 20 of them.
BONES: tuple[tuple[int, int], ...] = tuple((c[i], c[i + 1]) for c in CHAINS for i in range(4))
