"""
Reading SB3 ``Monitor`` logs (``*.monitor.csv``, and their gzip-compressed ``*.monitor.csv.gz``) for reports, strictly.

The merge is the one of :func:`stable_baselines3.common.monitor.load_results` (each file's times shifted by its
header's ``t_start``, episodes sorted by finishing time, times counted from the earliest ``t_start``), with what a
report over many runs needs on top:

* a file that cannot be read (empty, not UTF-8, no ``#{"t_start": ...}`` header line, no ``r``/``l``/``t`` column,
  a row with the wrong number of fields or a non-numeric ``r``/``l``/``t``) is named in a :class:`MonitorFileError`
  (``on_error="raise"``) or skipped with a warning that names it (``on_error="skip"``); SB3's reader fails inside
  pandas without the file name;
* a last line without its newline, or with fields missing, is an episode the ``Monitor`` was writing when its
  process died: it is never counted (dropped with a warning naming the file, in both modes);
* ``timesteps``: cumulative env steps over all envs of the run, in that order;
* a ``*.monitor.csv.gz`` (a finished run's log, compressed for committing) is read as the log it holds; next to its
  uncompressed twin (an unpacked copy) only the twin is read.
"""

from __future__ import annotations

import csv
import glob
import gzip
import io
import json
import os
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING
from zlib import error as zlib_error

from stable_baselines3.common.monitor import LoadMonitorResultsError, Monitor, get_monitor_files

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["ON_ERROR", "MonitorFileError", "load_episodes", "monitor_files", "read_episodes", "read_monitor_file"]

#: what the readers do with an unreadable file
ON_ERROR = ("skip", "raise")
#: what a gzip-compressed Monitor log's name ends with
GZ_EXT = Monitor.EXT + ".gz"
#: columns every Monitor log has (episode reward, length, finishing time in seconds after ``t_start``)
REQUIRED_COLUMNS = ("r", "l", "t")


class FileProblem(Exception):
    """
    Base of the errors of a log file that cannot be read: the message starts with the file's path.

    :param path: the file
    :param reason: what is wrong with it
    """

    def __init__(self, path: str, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


class MonitorFileError(FileProblem, LoadMonitorResultsError):
    """A ``*.monitor.csv`` file that cannot be read (:class:`FileProblem`: ``path``, ``reason``)."""


def check_on_error(on_error: str) -> None:
    """
    :param on_error: the value to check
    :raises ValueError: unless it is one of :data:`ON_ERROR`
    """
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")


def _complete_rows(path: str, text: str) -> tuple[float, str, int]:
    """The header's ``t_start``, the CSV text of the complete rows and the number of dropped (truncated) lines."""
    if not text:
        raise MonitorFileError(path, "empty file (no Monitor header line)")
    # split on "\n" only (str.splitlines also splits on form feeds and Unicode separators a field may hold)
    lines = [line + "\n" for line in text.split("\n")]
    lines[-1] = lines[-1][:-1]  # "" after a final newline, else the unterminated last line
    if not lines[-1]:
        lines.pop()
    try:
        header = json.loads(lines[0][1:]) if lines[0].startswith("#") else None
    except json.JSONDecodeError:
        header = None
    t_start = header.get("t_start") if isinstance(header, dict) else None
    if not isinstance(t_start, (int, float)) or isinstance(t_start, bool):
        raise MonitorFileError(path, 'line 1 is not a Monitor header (#{"t_start": <seconds>, ...})')
    if len(lines) < 2 or not lines[1].endswith("\n"):
        raise MonitorFileError(path, "no column line after the header")
    columns = next(csv.reader([lines[1]]))
    missing = [c for c in REQUIRED_COLUMNS if c not in columns]
    if missing:
        raise MonitorFileError(path, f"no {', '.join(map(repr, missing))} column (columns: {columns})")
    wanted = [columns.index(c) for c in REQUIRED_COLUMNS]
    rows = lines[2:]
    dropped = 0
    if rows and (not rows[-1].endswith("\n") or len(next(csv.reader([rows[-1]]), [])) < len(columns)):
        rows, dropped = rows[:-1], 1  # the episode being written when the process died
    for number, fields in enumerate(csv.reader(rows), start=3):
        if not fields:
            continue  # a blank line
        if len(fields) != len(columns):
            raise MonitorFileError(path, f"line {number} has {len(fields)} fields, the header {len(columns)}")
        for index in wanted:
            try:
                float(fields[index])
            except ValueError:
                raise MonitorFileError(
                    path, f"line {number}: {columns[index]!r} is not a number ({fields[index]!r})"
                ) from None
    return float(t_start), lines[1] + "".join(rows), dropped


def read_log_text(path: str, error: Callable[[str, str], Exception]) -> str:
    """
    The text of a log file (a Monitor or a progress log), gunzipped when ``path`` ends with ``.gz``.

    :param path: the file
    :param error: the exception to raise, called with the path and what is wrong
    :return: the file's text
    :raises Exception: ``error(path, reason)``, for a file that cannot be read, is not a complete gzip file or is not
        UTF-8
    """
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
        if path.endswith(".gz"):
            try:
                raw = gzip.decompress(raw)
            except (OSError, EOFError, zlib_error) as exc:
                raise error(path, f"not a complete gzip file ({exc})") from None
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(path, f"not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise error(path, f"cannot be read ({exc.strerror or exc})") from None


def read_monitor_file(path: str) -> tuple[pd.DataFrame, float]:
    """
    One ``Monitor`` log, checked row by row.

    :param path: a ``*.monitor.csv`` file, or a gzip-compressed ``*.monitor.csv.gz``
    :return: its complete episodes (``t`` as written: seconds after ``t_start``) and the header's ``t_start``
    :raises MonitorFileError: naming the file and what is wrong with it (see the module docstring)
    """
    import pandas as pd

    text = read_log_text(path, MonitorFileError)
    t_start, body, dropped = _complete_rows(path, text.replace("\r\n", "\n"))
    if dropped:
        warnings.warn(f"{path}: last line is incomplete (the process died while writing it); not counted", stacklevel=2)
    return pd.read_csv(io.StringIO(body), index_col=None), t_start


def monitor_files(path: str, recursive: bool = False) -> list[str]:
    """
    :param path: a folder, or one ``*.monitor.csv`` (or ``*.monitor.csv.gz``) file
    :param recursive: also look in sub-folders
    :return: the ``Monitor`` logs (:func:`stable_baselines3.common.monitor.get_monitor_files`) and the compressed ones
        without an uncompressed twin, sorted
    """
    if os.path.isfile(path):
        return [path]
    if not recursive:
        files = get_monitor_files(path) + glob.glob(os.path.join(path, "*" + GZ_EXT))
    else:
        files = [os.path.join(d, f) for d, _, names in os.walk(path) for f in names if f.endswith((Monitor.EXT, GZ_EXT))]
    plain = {f for f in files if f.endswith(Monitor.EXT)}
    return sorted(f for f in files if not (f.endswith(".gz") and f[: -len(".gz")] in plain))


def load_episodes(path: str, recursive: bool = False, on_error: str = "skip") -> pd.DataFrame:
    """
    The episodes of the ``Monitor`` logs of one run (several envs merged in the order they finished, as
    :func:`stable_baselines3.common.monitor.load_results` merges them: by ``t`` + the file's ``t_start``).

    :param path: a folder holding ``*.monitor.csv`` (or ``*.monitor.csv.gz``) files, or one such file
    :param recursive: also read monitor files in sub-folders
    :param on_error: an unreadable file: ``"skip"`` it with a warning naming it, or ``"raise"``
        :class:`MonitorFileError`. A truncated last line is dropped (with a warning) either way.
    :return: columns ``r``, ``l``, ``t`` (seconds after the earliest ``t_start``), ``timesteps`` and any logged info
        keywords (e.g. ``is_success``); no rows when no file holds a finished episode
    :raises FileNotFoundError: when there is no monitor file
    :raises MonitorFileError: for an unreadable file with ``on_error="raise"``
    """
    return read_episodes(path, recursive, on_error)[0]


def read_episodes(path: str, recursive: bool = False, on_error: str = "skip") -> tuple[pd.DataFrame, list[str]]:
    """
    :func:`load_episodes`, and the reasons the files it skipped were skipped.

    :param path: a folder holding ``*.monitor.csv`` files, or one such file
    :param recursive: also read monitor files in sub-folders
    :param on_error: ``"skip"`` or ``"raise"`` (see :func:`load_episodes`)
    :return: the episodes and one ``"<file>: <reason>"`` per skipped file
    """
    import pandas as pd

    check_on_error(on_error)
    files = monitor_files(path, recursive)
    if not files:
        raise FileNotFoundError(f"No Monitor log (*{Monitor.EXT}) in {path}")
    frames, starts, skipped = [], [], []
    for file in files:
        try:
            frame, t_start = read_monitor_file(file)
        except MonitorFileError as exc:
            if on_error == "raise":
                raise
            warnings.warn(f"{exc}; file skipped", stacklevel=3)
            skipped.append(str(exc))
            continue
        starts.append(t_start)
        if len(frame):
            frame["t"] = frame["t"].astype("float64") + t_start
            frames.append(frame)
    if not frames:
        return pd.DataFrame({"r": [], "l": [], "t": [], "timesteps": []}), skipped
    df = pd.concat(frames, ignore_index=True).sort_values("t", kind="stable").reset_index(drop=True)
    df["t"] -= min(starts)
    df["timesteps"] = df["l"].cumsum()
    return df, skipped
