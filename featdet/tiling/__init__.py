"""Tiled detection of large clouds (``tile_points``): the labels of the untiled run.

:mod:`.run` cuts the cloud, runs its tiles and reduces their results, :mod:`.tile` detects one tile
and certifies its halo, :mod:`.geometry` holds the tiles' cells,
halos and the distances that certify them, :mod:`.stats` reduces the global statistics from
the tiles, :mod:`.filter` runs the normal filter in tiles and :mod:`.slabs` the whole-region
slabs where its gate declines, and :mod:`.maps` runs the tiles (a process pool, a Dask cluster).
"""

from .geometry import Tile, kd_cells, tile_of
from .maps import dask_map, process_map
from .run import MapTiles, detect_tiled
from .tile import TileResult, TileTask, first_halo, reach_lengths, run_tile

__all__ = ["MapTiles", "Tile", "TileResult", "TileTask", "dask_map", "detect_tiled", "first_halo", "kd_cells",
           "process_map", "reach_lengths", "run_tile", "tile_of"]
