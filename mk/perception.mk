# mk/perception.mk: the perception bench (faces + emotion at 640x480 against fer, agreement with fer, smallest face, tracker CPU, badge decode rates).
.PHONY: bench-perception
BENCHES += bench-perception
bench-perception: $(STAMP)
	$(PY) tools/bench_perception.py
