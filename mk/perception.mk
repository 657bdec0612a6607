# mk/perception.mk: the perception bench (faces + emotion latency at 640x480 per detector, badge decode rates).
.PHONY: bench-perception
BENCHES += bench-perception
bench-perception: $(STAMP)
	$(PY) tools/bench_perception.py
