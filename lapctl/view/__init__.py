"""The live view: what the controller sees and plans, in Foxglove, live and in recordings.

The loop hands a :class:`ViewSnapshot` to a :class:`ViewFeed` at the view's rate (a reference
assignment and a copy of the command, never a lock); a :class:`ViewPublisher` thread turns the
latest snapshot into Foxglove messages (:mod:`lapctl.view.scene`) and writes them to its sinks:
the Foxglove WebSocket server and the flight recorder (:mod:`lapctl.view.server`). docs/view.md
describes each panel and ``deploy/foxglove-layout.json`` (:mod:`lapctl.view.layout`).
"""

from lapctl.view.feed import LogEvent, ViewFeed, ViewSnapshot
from lapctl.view.scene import (
    TOPIC_ANNOTATIONS,
    TOPIC_IMAGE,
    TOPIC_LOG,
    TOPIC_PLOTS,
    TOPICS,
    ViewGeometry,
    ViewScene,
    channel_specs,
)
from lapctl.view.server import (
    FoxgloveSink,
    RecorderSink,
    ViewPublisher,
    ViewServer,
    view_url,
)

__all__ = [
    "TOPICS",
    "TOPIC_ANNOTATIONS",
    "TOPIC_IMAGE",
    "TOPIC_LOG",
    "TOPIC_PLOTS",
    "FoxgloveSink",
    "LogEvent",
    "RecorderSink",
    "ViewFeed",
    "ViewGeometry",
    "ViewPublisher",
    "ViewScene",
    "ViewServer",
    "ViewSnapshot",
    "channel_specs",
    "view_url",
]
