"""Trajectory logs: MCAP recording (`record`), reading (`mcap_io.read_log`) and the viser replay.

    from gtsjax.logging import RecordConfig, record, read_log, resimulate
    record(RecordConfig(out="run.mcap", driver="ai", scenario="stage2"))
    log = read_log("run.mcap")          # log.episodes[0].cars["x"] -> (T, C) float32
    again = resimulate(log)             # the same poses, from the file's metadata alone

The channels, schemas and metadata are described in docs/logging.md.
"""

from gtsjax.logging.mcap_io import EpisodeLog, LogReadError, LogWriter, RecordedLog, read_log
from gtsjax.logging.record import RecordConfig, record, resimulate

__all__ = ["EpisodeLog", "LogReadError", "LogWriter", "RecordConfig", "RecordedLog", "read_log",
           "record", "resimulate"]
