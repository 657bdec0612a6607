# mk/console.mk: the operator console: make bench measures its cost (GREET latency paired off/on, its CPU, preview fps).
.PHONY: bench-console

bench-console: $(STAMP) $(NATIVE)/seagr-fwsim
	$(PY) tools/bench_console.py

BENCHES += bench-console
