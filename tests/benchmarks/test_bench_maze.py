"""Maze coverage on hand-made trajectories: only free cells actually reached count."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.suites.maze import MazeCoverage
from benchmarks.suites.task_envs import U_MAZE


def u_maze() -> MazeCoverage:
    # gymnasium-robotics' U-maze geometry: 5 x 5 cells of side 4, centred on the origin.
    return MazeCoverage(U_MAZE, scaling=4.0, x_center=10.0, y_center=10.0)


def test_free_cells_of_the_u_maze() -> None:
    maze = u_maze()
    assert maze.free.sum() == 7 and maze.share == 0.0
    # Cell (row i, column j) has its centre at ((j + 0.5) * 4 - 10, 10 - (i + 0.5) * 4).
    assert maze.cells([[-4.0, 4.0], [4.0, -4.0], [0.0, 0.0]]).tolist() == [[1, 1], [3, 3], [2, 2]]


def test_hand_made_trajectory() -> None:
    maze = u_maze()
    # Along the top corridor (cells (1,1), (1,2), (1,3)) and down the right side to (2,3).
    path = np.array([[-4.0, 4.0], [-3.0, 4.5], [0.0, 4.0], [4.0, 4.0], [4.0, 0.0]])
    maze.update(path)
    assert maze.share == pytest.approx(4 / 7)
    assert set(zip(*np.nonzero(maze.visited))) == {(1, 1), (1, 2), (1, 3), (2, 3)}
    # Revisits add nothing; a position inside a wall (the maze centre, (2, 2)) marks no cell.
    maze.update(path[:2])
    maze.update(np.zeros((1, 2)))
    assert maze.share == pytest.approx(4 / 7)


def test_preallocated_empty_rows_are_not_counted() -> None:
    # The original code's defect: the unfilled (zero) rows of a preallocated position buffer counted as
    # visits of the cell holding (0, 0). Only positions actually reached are passed in here; and even the
    # whole buffer adds nothing, since (0, 0) is the wall at the U-maze's centre.
    maze = u_maze()
    buffer = np.zeros((100, 2))
    buffer[:3] = [[-4.0, 4.0], [0.0, 4.0], [-4.0, -4.0]]
    maze.update(buffer[:3])  # the three filled rows
    assert maze.share == pytest.approx(3 / 7)
    maze.update(buffer)  # even all rows: the zeros fall in a wall cell and count for nothing
    assert maze.share == pytest.approx(3 / 7)
