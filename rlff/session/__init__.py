"""The session file format in one place: layout (topics, schemas, names), writer, reader,
integrity check and recovery. Pure format code: no hardware, no acquisition imports."""

import rlff.session.layout as _layout
from rlff.session.integrity import AttachmentCheck, FileCheck, check_file
from rlff.session.layout import *  # noqa: F403 - the layout's names are this package's API
from rlff.session.reader import (
    CaptureRecord,
    SessionContents,
    SessionFileError,
    TopicStats,
    is_complete,
    open_reader,
    read_capture,
    read_session,
)
from rlff.session.recover import RecoverError, RecoveryReport, copy_records, recover
from rlff.session.writer import MessageListener, SessionWriter

__all__ = [
    "AttachmentCheck", "CaptureRecord", "FileCheck", "MessageListener", "RecoverError",
    "RecoveryReport", "SessionContents", "SessionFileError", "SessionWriter", "TopicStats",
    "check_file", "copy_records", "is_complete", "open_reader", "read_capture", "read_session",
    "recover", *_layout.__all__,
]
