"""The venue: robots of one venue share an MQTT broker (protocol/VENUE.md). How the parts fit:

    options.py    --mqtt and its options -> VenueConfig (config_from_args); VenueError for anything unusable
    wire.py       what both ends share: the paho client (make_client), the venue hash and salt id, clean_text,
                  a greeted-today marker checked (read_marker)
    outbox.py     the robot's durable SQLite queue: records wait there for the broker's PUBACK, kept for replays
    greeted.py    who was greeted today (GreetedToday): memory for the greeting path, markers in the same file
    ranges.py     replay ranges: asked for (merged) and sent again lately (RecentlySent, at most 64 ranges)
    netloop.py    paho's network loop turned by the bridge's own thread (ClientLoop: select, wake-up, reconnect)
    bridge.py     VenueBridge, the robot's side (seagr-host run --mqtt): a subscriber of the session's records
                  and ONE thread: records -> outbox -> broker, the retained status read from the session's
                  summary fold, a visitor's marker once the board ACKed their GREET, replays, venue STOP/RESUME
                  handed to the session's operator, every robot's status for the console's venue page
    view.py       the robots' statuses as rows and terminal lines (StatusBoard, view_of, render_view)
    consumers.py  the venue's side, each with a client of its own: RecordStream, venue_command / venue_cli
                  (seagr-host stop|resume --venue), VenueWatcher (seagr-host venue)

Imports run downward only: options <- wire <- outbox <- greeted <- bridge; view, netloop and ranges below bridge and consumers.
"""
