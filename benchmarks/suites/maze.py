"""Maze coverage (thesis Fig. 3.3C): the share of a maze's free cells that the torso has visited.

The cells come from the env's ``maze_map`` and ``maze_size_scaling`` (gymnasium-robotics' ``Maze``: cell
(row i, column j) has its centre at x = (j + 0.5) s - x_center, y = y_center - (i + 0.5) s). Only
positions actually reached mark cells: the original code counted the unfilled rows of a preallocated
position buffer (zeros, i.e. the maze centre) as visited, which this class cannot do.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class MazeCoverage:
    """Visited free cells of a maze.

    :param maze_map: rows of cells; 1 is a wall, anything else (0, "r", "g", "c") is free.
    :param scaling: side of a cell in world units.
    :param x_center: world x of the map's centre (``Maze.x_map_center``).
    :param y_center: world y of the map's centre (``Maze.y_map_center``).
    """

    def __init__(
        self, maze_map: Sequence[Sequence], scaling: float, x_center: float, y_center: float
    ) -> None:
        self.free = np.array([[cell != 1 for cell in row] for row in maze_map], dtype=bool)
        self.scaling, self.x_center, self.y_center = float(scaling), float(x_center), float(y_center)
        self.visited = np.zeros_like(self.free)

    @classmethod
    def from_env(cls, env: object) -> MazeCoverage:
        """From a (wrapped) gymnasium-robotics maze env."""
        maze = env.get_wrapper_attr("maze")
        return cls(maze.maze_map, maze.maze_size_scaling, maze.x_map_center, maze.y_map_center)

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """(row, column) of each (x, y), shape (n, 2); positions outside the map are clipped to it."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        col = np.floor((xy[:, 0] + self.x_center) / self.scaling).astype(int)
        row = np.floor((self.y_center - xy[:, 1]) / self.scaling).astype(int)
        rows, cols = self.free.shape
        return np.stack([np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1)], axis=1)

    def update(self, xy: np.ndarray) -> None:
        """Mark the free cells of the positions (n, 2); a position in a wall cell marks nothing."""
        cells = self.cells(xy)
        keep = self.free[cells[:, 0], cells[:, 1]]
        self.visited[cells[keep, 0], cells[keep, 1]] = True

    @property
    def share(self) -> float:
        """Visited free cells / free cells, in [0, 1]."""
        return float(self.visited.sum() / self.free.sum())
