"""The operator console: a local web page showing a session live (state, sonar, preview, greeting feed), with STOP/RESUME and calibration.

server.Console is a session hook: Session(..., hooks=[Console("127.0.0.1", 8080)]) opens it after the
link and closes it first. It reads the session's record stream as one more bus subscriber (its own
thread and bounded queue, so greeting never waits for it) and, only while a browser shows the
preview, the newest camera image. Other features add pages: console.pages.append(app.Page(...))
before the session opens. options has run's and demo's --console options.
"""
