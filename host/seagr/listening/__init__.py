"""Listening: audio in (a microphone or replayed WAV files), the voice-activity detector, the recogniser and the Listener thread."""
