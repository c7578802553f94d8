"""Flight recorder: MCAP files of every input, command, state transition and cycle."""

from lapctl.recorder.reader import (
    RecordingError,
    RecordingInfo,
    read_metadata,
    read_recording,
    read_recordings,
    recording_files,
)
from lapctl.recorder.recorder import ChannelSpec, Recorder, RecorderStats
from lapctl.recorder.records import (
    command_message,
    cycle_message,
    recording_metadata,
    state_message,
)
from lapctl.recorder.schemas import CH_COMMAND, CH_CYCLE, CH_IN_PREFIX, CH_RECORDER, CH_STATE

__all__ = [
    "CH_COMMAND",
    "CH_CYCLE",
    "CH_IN_PREFIX",
    "CH_RECORDER",
    "CH_STATE",
    "ChannelSpec",
    "Recorder",
    "RecorderStats",
    "RecordingError",
    "RecordingInfo",
    "command_message",
    "cycle_message",
    "read_metadata",
    "read_recording",
    "read_recordings",
    "recording_files",
    "recording_metadata",
    "state_message",
]
