"""The named maps of the 2-D maze: lists of wall segments ``[x1, y1, x2, y2]``.

The table the configs' ``env.map`` choices come from; it needs no torch.
"""

MAPS: dict[str, list[list[float]]] = {
    "wall": [[-0.1, 1.0, 0.1, -0.2]],
    "open": [],
}
