"""map.png's picture of a large map: drawn from blocks of cells (matplotlib's resampling of the
whole image cost about 80 bytes a cell: 750 MB for a 9 M-cell map), walls kept, in place."""

from __future__ import annotations

import numpy as np

from pcavoid.mapping.grid import FREE, OCCUPIED, UNKNOWN
from pcavoid.reports.map_png import reduced


def test_a_small_map_is_drawn_cell_for_cell() -> None:
    image = np.full((30, 40), FREE, np.uint8)
    shown, k = reduced(image, 600)
    assert k == 1 and shown is image


def test_a_large_map_is_drawn_in_blocks_that_keep_thin_walls_in_place() -> None:
    h, w = 7, 4001  # rows top-down; 3 cells a block for a side of 2000 px
    image = np.full((h, w), FREE, np.uint8)
    image[:, 2000:2100] = UNKNOWN
    image[5, 3001] = OCCUPIED  # one cell of wall: row 1 from the bottom, column 3001
    shown, k = reduced(image, 2000)
    assert k == 3 and shown.shape == (3, 1334)
    # padded at the top (2 rows) and on the right: the bottom-left corner stays the origin
    rows, cols = np.nonzero(shown == OCCUPIED)
    assert rows.tolist() == [2] and cols.tolist() == [3001 // 3]
    assert (shown[:, 2001 // 3 : 2099 // 3] == UNKNOWN).all()
    assert set(np.unique(shown).tolist()) == {OCCUPIED, UNKNOWN, FREE}  # no padding value shows
