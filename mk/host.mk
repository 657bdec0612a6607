# mk/host.mk: the Python host: make demo needs the native firmware simulator; make bench measures the host (registry load, zone entered -> GREET, a simulated day).
.PHONY: bench-host bench-day

# The demo runs the whole pipeline against build/native/seagr-fwsim (mk/firmware.mk builds it).
demo: $(NATIVE)/seagr-fwsim

bench-host: $(STAMP) $(NATIVE)/seagr-fwsim
	$(PY) tools/bench_host.py

# A day at the booth: RSS over a simulated 10-hour run, report time on its log, a 1,000,000-row registry.
bench-day: $(STAMP)
	$(PY) tools/bench_day.py

BENCHES += bench-host bench-day

# STOP from each source (key, control socket, console, venue) to the board on a real run (DESIGN: <= 50 ms).
.PHONY: bench-stop
bench-stop: $(STAMP) $(NATIVE)/seagr-fwsim
	$(PY) tools/bench_stop.py

BENCHES += bench-stop
