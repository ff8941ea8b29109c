"""
Reading a run's SB3 logger records for reports: ``progress.csv`` in the run folder (written by ``python -m
sb3_branching train``, :mod:`sb3_branching.common.progress_log`), or ``progress.csv.gz`` (a finished run's log,
compressed for committing; next to its uncompressed twin only the twin is read). One row per ``logger.dump``, one
column per key (``time/total_timesteps``, ``train/std/<branch>``, ``pretrain/loss``, ``bc/loss``, ...); a key a row
did not record is empty (NaN). A run without a progress log (runs older than it, or not trained by the CLI) has none:
the plots leave it out.
"""

from __future__ import annotations

import io
import os
from typing import TYPE_CHECKING

from sb3_branching.common.progress_log import PROGRESS_FILE
from sb3_branching.report.monitor import FileProblem, read_log_text

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ProgressLogError", "progress_log_file", "read_progress_log"]


class ProgressLogError(FileProblem, ValueError):
    """A progress log that cannot be read (:class:`~sb3_branching.report.monitor.FileProblem`: ``path``, ``reason``)."""


def progress_log_file(run_dir: str) -> str | None:
    """
    :param run_dir: a run folder
    :return: its ``progress.csv``, else its ``progress.csv.gz``, else ``None``
    """
    for name in (PROGRESS_FILE, PROGRESS_FILE + ".gz"):
        path = os.path.join(run_dir, name)
        if os.path.isfile(path):
            return path
    return None


def read_progress_log(path: str) -> pd.DataFrame:
    """
    One progress log. A last line without its newline (a row being written when the process died) is left out.

    :param path: a ``progress.csv`` or a gzip-compressed ``progress.csv.gz``
    :return: its rows, one column per key (numbers as floats, empty fields as NaN); no rows for a file without any
    :raises ProgressLogError: naming the file, for one that is not a complete gzip file, not UTF-8 or no CSV table
    """
    import pandas as pd

    text = read_log_text(path, ProgressLogError)
    text = text[: text.rfind("\n") + 1]  # complete lines only
    if not text.strip():
        return pd.DataFrame()
    try:
        return pd.read_csv(io.StringIO(text), index_col=None)
    except (pd.errors.ParserError, ValueError) as exc:
        raise ProgressLogError(path, f"not a CSV table ({str(exc).strip()})") from None
