"""The record stream and its sinks: one typed record per thing that happens, stamped once by the bus and read by
every consumer (the summary fold, the terminal, the JSON-lines log, the report, the console, the venue bridge).

    bus = RecordBus()
    sub = bus.subscribe("console", callback)          # callback(record) on the subscriber's own thread
    sub = bus.subscribe("fold", fold.add_record, inline=True)  # cheap, never-blocking folds only

A threaded subscriber has a bounded queue (queue_size records); when it is full the record is dropped
for that subscriber only and counted. An exception in a callback is counted and remembered, never
raised into the publisher. bus.health() lists every subscriber's delivered/dropped/failed counts;
bus.flush() waits until the queues are empty, bus.close() stops the threads.

kinds.py: the record types; bus.py: RecordBus and Subscription; summary.py: the one fold; log.py: the JSON-lines
log and its reader; terminal.py: the terminal lines; report.py: tables and plots of a log.
"""
from .bus import QUEUE_SIZE, RecordBus, Subscription
from .kinds import (
                    BadgeRead,
                    BoardEvent,
                    Camera,
                    ConsentDecided,
                    Deadline,
                    DecisionMade,
                    EmotionEstimated,
                    GreetRefused,
                    GreetSent,
                    LinkChange,
                    Microphone,
                    Notice,
                    Record,
                    ReplyHeard,
                    SecondTurn,
                    Session,
                    Speech,
                    StatusSample,
                    VisitStarted,
                    wall_now,
)

__all__ = ["QUEUE_SIZE", "RecordBus", "Subscription", "BadgeRead", "BoardEvent", "Camera", "ConsentDecided", "Deadline",
           "DecisionMade", "EmotionEstimated", "GreetRefused", "GreetSent", "LinkChange", "Microphone", "Notice", "Record",
           "ReplyHeard", "SecondTurn", "Session",
           "Speech", "StatusSample", "VisitStarted", "wall_now"]
