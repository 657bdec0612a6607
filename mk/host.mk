# mk/host.mk: the Python host: make demo needs the native firmware simulator; make bench measures the host (registry load, zone entered -> GREET).
.PHONY: bench-host

# The demo runs the whole pipeline against build/native/seagr-fwsim (mk/firmware.mk builds it).
demo: $(NATIVE)/seagr-fwsim

bench-host: $(STAMP) $(NATIVE)/seagr-fwsim
	$(PY) tools/bench_host.py

BENCHES += bench-host
