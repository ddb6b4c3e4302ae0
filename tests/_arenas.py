"""Arena files shared by several tests."""

from __future__ import annotations

CORRIDOR = """
name = "corridor"
[boundary]
points = [[0, 0], [1000, 0], [1000, 200], [0, 200], [0, 0]]
[lamp]
position = [900, 100]
[start]
pose = [200, 100, {heading}]
[goal]
center = [900, 100]
radius = 100
"""
"""A 1000 x 200 mm corridor, nothing in it, the lamp at its far end 700 mm ahead of the start
(``{heading}``: the start's heading in degrees, for ``str.format``)."""
