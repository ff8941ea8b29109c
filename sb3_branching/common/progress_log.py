"""
A training run's SB3 logger records as one CSV file, ``progress.csv``, that goes on across the run's resumed
segments: every ``logger.dump`` is one row (the keys recorded since the last dump: ``time/*``, ``rollout/*``,
``train/*``, a demonstration callback's ``pretrain/*`` and ``bc/*``), one column per key, in SB3's CSV format
(:class:`stable_baselines3.common.logger.CSVOutputFormat`: a row leaves the keys it did not record empty; when a key
appears for the first time, the file is rewritten with the new column, empty in the earlier rows).

:class:`ProgressLog` adds the writer to the model's logger, beside its other outputs (the console table is
unchanged). An existing file is continued (:class:`ContinuedCSVOutputFormat`): a resumed run appends its rows to the
rows kept from before its checkpoint (:func:`sb3_branching.common.checkpoints.cut_progress_log`).
"""

from __future__ import annotations

import csv
import os

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import CSVOutputFormat, KVWriter

__all__ = ["PROGRESS_FILE", "TIMESTEPS_KEY", "ContinuedCSVOutputFormat", "ProgressLog"]

#: the progress log's name in a run folder (SB3's ``configure`` names its CSV output so, too)
PROGRESS_FILE = "progress.csv"
#: the key of the env steps of a row (recorded by SB3's ``_dump_logs`` and ``EvalCallback``; pretraining rows lack it)
TIMESTEPS_KEY = "time/total_timesteps"


class ContinuedCSVOutputFormat(CSVOutputFormat):
    """
    SB3's CSV output that continues an existing file instead of truncating it: its columns are those of the file's
    header line, new rows are appended, and a new key rewrites the file with the extra column as SB3's writer does
    (earlier rows get an empty field). A missing or empty file is started as SB3 starts it.

    :param filename: the CSV file (a complete log: every line ends with a newline and has the header's fields;
        :func:`~sb3_branching.common.checkpoints.cut_progress_log` leaves it so)
    """

    def __init__(self, filename: str):
        if not os.path.isfile(filename) or os.path.getsize(filename) == 0:
            super().__init__(filename)
            return
        with open(filename, newline="") as fh:
            keys = next(csv.reader([fh.readline()]), [])
        # CSVOutputFormat's own attributes, with the file opened for update (its "w+" would truncate it)
        self.file = open(filename, "r+")  # closed by close(), as SB3's writer's
        self.file.seek(0, os.SEEK_END)
        self.keys = keys
        self.separator = ","
        self.quotechar = '"'


class ProgressLog(BaseCallback):
    """
    Write the model's logger records to ``<folder>/progress.csv`` (:data:`PROGRESS_FILE`) during ``learn``,
    continuing the file when it exists (:class:`ContinuedCSVOutputFormat`).

    The writer joins the logger when ``learn`` initialises its callbacks (after SB3 configured the logger, before
    any callback's ``on_training_start``: the pretraining of a
    :class:`~sb3_branching.callbacks.LearnFromDemonstrations` there is logged) and leaves it at the end of training.

    :param folder: the run folder (created if missing)
    :param verbose: 1: print the file's path at the start
    """

    def __init__(self, folder: str, verbose: int = 0):
        super().__init__(verbose)
        self.folder = folder
        self.output: ContinuedCSVOutputFormat | None = None
        self._formats: list[KVWriter] = []  # the output list of the logger the writer joined

    @property
    def path(self) -> str:
        """The progress log's path."""
        return os.path.join(self.folder, PROGRESS_FILE)

    def _init_callback(self) -> None:
        self.close()  # a writer of an earlier learn() call
        os.makedirs(self.folder, exist_ok=True)
        self.output = ContinuedCSVOutputFormat(self.path)
        self._formats = self.logger.output_formats
        self._formats.append(self.output)
        if self.verbose:
            print(f"Logging to {self.path}")

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Take the writer off the logger and close the file (every row is on disk: SB3 flushes after each)."""
        if self.output is None:
            return
        if self.output in self._formats:
            self._formats.remove(self.output)
        self.output.close()
        self.output = None
