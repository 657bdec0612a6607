# mk/gestures.mk: make bench measures the bow reply on synthetic head movements (tools/bench_bow.py, build/bench/bow.json; about 5 minutes on two cores).
.PHONY: bench-bow

bench-bow: $(STAMP)
	$(PY) tools/bench_bow.py

BENCHES += bench-bow
