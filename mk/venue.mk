# mk/venue.mk: the venue over MQTT: make bench runs 20 robots' bridges x 100 visits a minute through a real Mosquitto on loopback.
.PHONY: bench-venue

bench-venue: $(STAMP)
	$(PY) tools/bench_venue.py

BENCHES += bench-venue
