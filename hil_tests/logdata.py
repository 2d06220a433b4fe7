"""A bus log as arrays: :mod:`canhil.logdata` (the scenarios' old import path)."""

from canhil.logdata import LogData, MessageLog, load_log

__all__ = ["LogData", "MessageLog", "load_log"]
