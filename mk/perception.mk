# mk/perception.mk: the perception bench (faces + emotion at 640x480 against fer, agreement with fer, smallest face, tracker CPU, badge decode rates) and greeting on a busy machine.
.PHONY: bench-perception bench-busy
BENCHES += bench-perception bench-busy
bench-perception: $(STAMP)
	$(PY) tools/bench_perception.py

# The demo scene against seagr-fwsim with two competing busy processes: the right culture, zone entered -> GREET p95.
bench-busy: $(STAMP) $(NATIVE)/seagr-fwsim
	$(PY) tools/bench_busy.py
