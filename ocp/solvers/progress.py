"""One progress line per iteration: the callback that ``verbose=True`` installs.

:class:`ProgressPrinter` is a solver ``callback``: it takes an
:class:`ocp.Iterate` and prints a header (at iteration 0) and one line::

     lbfgs  iter     objective  |grad|inf  time [s]    s/eval
               0  1.859682e-01  3.259e-04      0.00  8.11e-04

The columns are :class:`Column` values, listed in :data:`COLUMNS`; pass
``columns`` to choose others, or ``extra_columns`` to append some.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

from ..solution import Iterate

__all__ = ["COLUMNS", "Column", "ProgressPrinter"]


@dataclass(frozen=True)
class Column:
    """One column of the progress lines.

    header : its title in the header line.
    width : characters; the header and every cell are right-aligned to it.
    cell : ``cell(iterate) -> str``, the text of the cell for one iterate.
    """

    header: str
    width: int
    cell: Callable[[Iterate], str]


COLUMNS: tuple[Column, ...] = (
    Column("iter", 5, lambda it: f"{it.iteration:d}"),
    Column("objective", 13, lambda it: f"{it.objective:.6e}"),
    Column("|grad|inf", 10, lambda it: f"{it.grad_norm:.3e}"),
    Column("time [s]", 9, lambda it: f"{it.time:.2f}"),
    Column("s/eval", 9, lambda it: f"{it.time_per_evaluation:.2e}"),
)


class ProgressPrinter:
    """Solver callback printing a header at iteration 0 and one line per iteration.

    Parameters
    ----------
    label : shown right-aligned at the start of the header (the solver's name).
    stream : where lines go; None for ``sys.stdout`` at the time of printing.
    columns : the columns, default :data:`COLUMNS`.
    extra_columns : columns appended after them (e.g. a keyframe error).
    label_width : characters of the label column, which is blank in the iteration lines.
    separator : between two columns.

    A subclass changes the start of each line with :meth:`prefix` and where
    lines go with :meth:`write`.
    """

    def __init__(self, label: str = "", stream: TextIO | None = None, *,
                 columns: Sequence[Column] | None = None, extra_columns: Sequence[Column] = (),
                 label_width: int = 6, separator: str = " "):
        self.label = label
        self.stream = stream
        self.columns = tuple(COLUMNS if columns is None else columns) + tuple(extra_columns)
        self.label_width = label_width
        self.separator = separator

    def __call__(self, it: Iterate) -> None:
        if it.iteration == 0:
            self.write(self.header(), flush=False)
        self.write(self.line(it))

    def prefix(self, header: bool) -> str:
        """The start of the header (``header`` True) or of an iteration line."""
        label = self.label if header else ""
        return f"{label:>{self.label_width}}{self.separator}"

    def header(self) -> str:
        return self.prefix(True) + self.separator.join(f"{c.header:>{c.width}}" for c in self.columns)

    def line(self, it: Iterate) -> str:
        return self.prefix(False) + self.separator.join(f"{c.cell(it):>{c.width}}" for c in self.columns)

    def write(self, text: str, flush: bool = True) -> None:
        print(text, file=sys.stdout if self.stream is None else self.stream, flush=flush)
