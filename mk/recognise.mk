# mk/recognise.mk: the second turn's recogniser bench (generated replies: espeak-ng, sox variants, Piper; noise at 20/10/5 dB SNR; non-greetings): right culture, false adaptations, recognise ms, CPU, the reply threshold.
.PHONY: bench-listen
BENCHES += bench-listen
bench-listen: $(STAMP)
	$(PY) tools/bench_listen.py
